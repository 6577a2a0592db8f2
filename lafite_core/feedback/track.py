"""What the feedback loop keeps about each env between its queries (:class:`EnvTrack`: the
reference state, the actions and frames since it), and the made-up query a teacher's start-up
check is asked (:func:`probe_query`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lafite_core.envs.tasks import TaskSpec
from lafite_core.values import Query, SceneState, Transition

MAX_ACTIONS_KEPT = 32
MAX_FRAMES_KEPT = 32
"""Frames kept per env for :attr:`Transition.frames`: the reference state's and the latest ones."""


def anchor_size(task: TaskSpec) -> int:
    """The length of :meth:`EnvTrack.features` for ``task``."""
    return 3 * (1 + len(task.objects)) + 1 + (1 if task.goal_measure else 0) + 2


def anchor_features(
    tracks: Sequence[EnvTrack], task: TaskSpec, scenes: Sequence[SceneState], step: int, done: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Every env's :meth:`EnvTrack.features` after step ``step``, before the ended episodes restart:
    the observations' (zeros for an env that ended: its next episode's first step, where nothing has
    moved or been asked yet) and the ended episodes' last (``infos["final_obs"]``)."""
    final = np.stack([t.features(task, scenes[i], step) for i, t in enumerate(tracks)])
    now = final.copy()
    now[np.asarray(done, dtype=bool)] = 0.0
    return now, final


def probe_query(task: TaskSpec, describe: Callable[[TaskSpec, Transition], str]) -> Query:
    """A made-up query for :meth:`FeedbackSource.check`: the gripper, open, moves 5 cm straight
    down toward the task's ``reach`` object (a good move on every built-in task)."""
    objects = {name: (0.1 * i, 0.1 * i, 0.83) for i, name in enumerate(task.objects)}
    objects[task.reach] = (0.0, 0.0, 0.83)
    measures = {task.goal_measure: 0.0} if task.goal_measure else {}
    before = SceneState(objects={"gripper": (0.0, 0.0, 1.03), **objects}, gripper_opening=0.078, measures=measures)
    after = SceneState(
        objects={"gripper": (0.0, 0.0, 0.98), **objects}, gripper_opening=0.078, measures=measures, step=4
    )
    tr = Transition(before, after, tuple((0.0, 0.0, -1.0, -1.0) for _ in range(4)), before)
    return Query(0, 3, task.name, tr, describe(task, tr), task.phase(before))


@dataclass
class EnvTrack:
    """What the loop keeps about one env between its queries."""

    anchor: SceneState | None = None
    """The reference state the next query's motion starts from (``feedback.reference``)."""
    previous: SceneState | None = None
    """The scene one step ago (``Transition.previous``)."""
    actions: list[tuple[float, ...]] = field(default_factory=list)
    """Actions since the reference state (the latest :data:`MAX_ACTIONS_KEPT`)."""
    frames: list[Any] = field(default_factory=list)
    """Camera frames since the reference state, when the envs render (:data:`MAX_FRAMES_KEPT`)."""
    episode_steps: int = 0
    """Steps of the current episode, this one included."""
    last_query_step: int = -1
    """Vector step of the last query (or of the episode's start)."""
    advice: tuple[int, int, int, int] | None = None
    """The teacher's advice at the last query, for the actions until the next (``feedback.advice``)."""
    episode: int = 0
    """Episodes started (the run's first included)."""

    def restart(self, scene: SceneState | None, frame: Any = None) -> None:
        """A new episode (or the run's start) from ``scene``."""
        self.anchor = self.previous = scene
        self.actions, self.frames = [], ([] if frame is None else [frame])
        self.episode_steps = 0
        self.advice = None
        self.episode += 1

    def push(self, action: Sequence[float], frame: Any = None) -> None:
        """One more step of the episode: its action and, when the envs render, its frame."""
        self.episode_steps += 1
        self.actions.append(tuple(round(float(a), 3) for a in action))
        if len(self.actions) > MAX_ACTIONS_KEPT:
            del self.actions[0]
        if frame is not None:
            self.frames.append(frame)
            if len(self.frames) > MAX_FRAMES_KEPT:
                del self.frames[1]  # keep the reference state's frame

    def rebase(self, scene: SceneState) -> None:
        """The reference state moves to ``scene``: the next motion starts there."""
        self.anchor, self.actions, self.frames = scene, [], self.frames[-1:]

    def features(self, task: TaskSpec, scene: SceneState, step: int) -> np.ndarray:
        """What the reward of the next verdict depends on besides ``scene`` (``train.options.critic_anchor``):
        the motion since the reference state (each object's displacement in metres, gripper first,
        the change of the opening and of the task's goal measure), then the steps since the
        reference state and since the last query, each over :data:`MAX_ACTIONS_KEPT` (at most 1)."""
        before = self.anchor or scene
        out = [now - then for name in ("gripper", *task.objects) for now, then in zip(
            scene.position(name), before.position(name), strict=True)]  # fmt: skip
        out.append(scene.gripper_opening - before.gripper_opening)
        if task.goal_measure:
            g = task.goal_measure
            out.append(scene.measures.get(g, 0.0) - before.measures.get(g, 0.0))
        since_query = min(step - self.last_query_step, MAX_ACTIONS_KEPT)  # start step - 1 at a (re)start
        out += [len(self.actions) / MAX_ACTIONS_KEPT, since_query / MAX_ACTIONS_KEPT]
        return np.asarray(out, dtype=np.float32)

    def transition(self, scene: SceneState) -> Transition:
        """The motion from the reference state to ``scene``."""
        before = self.anchor or scene
        previous = self.previous or before
        return Transition(before, scene, tuple(self.actions), previous, frames=tuple(self.frames))
