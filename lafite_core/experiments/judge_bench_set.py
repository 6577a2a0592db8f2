"""judge-bench's transition set: rolled out on a task (:func:`collect`), labelled by today's oracle
and scene text (:func:`label`) and balanced by phase and verdict (:func:`balance`).

Scripted good behaviour, perturbed and reversed versions of it and random behaviour, in windows
of ``k`` steps, so that every phase appears with good and bad moves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from lafite_core.envs.scenes import CLEARANCE
from lafite_core.envs.tasks import TaskSpec
from lafite_core.values import Query, SceneState, Transition

BEHAVIOURS = ("scripted", "perturbed", "random", "reversed")
"""How an episode of the set moves: the scripted solution; it with 40% of its steps random; random;
it with a third of its k-step windows moving backwards (bad moves of every phase: backing away from
the object, leaving it, lowering it or carrying it away from the goal)."""
REVERSED = 1 / 3
"""The share of windows a ``reversed`` episode plays backwards."""


SOLVER_OPTIONS: dict[str, dict[str, float]] = {
    # the can is 8 cm tall: hovering 4 cm above its centre put the fingers on its rim (it tipped
    # over); its grasp holds with the grip site up to ~4.5 cm above the centre; 60 steps are too
    # few for its 0.7 m carry (a brisk scripted solution takes 72-108 steps)
    "pick_place_can": {"hover": 0.09, "close_at": 0.02, "carry_speed": 1.0, "horizon": 150},
    # at a tenth of full speed the carry over cubeB (up 5 cm, across, down) does not fit in 150
    # steps; at full speed it takes ~80
    "stack": {"carry_speed": 1.0, "horizon": 120},
}
"""Per-task settings of :class:`ScriptedSolver` and of :func:`collect`'s episode length."""


class ScriptedSolver:
    """Reach the task's object from above, close on it, carry it to the goal, release there.

    ``hover``: metres above the object's centre to line up at before going down; ``close_at``:
    distance to its centre at which to close; ``carry_speed``: fraction of full speed while
    carrying. Where the scene reports a ``clearance_z``, the object is lifted to it first (and,
    for a goal below it, carried across at that height and lowered onto the goal from above).
    """

    def __init__(self, task: TaskSpec, hover: float = 0.04, close_at: float = 0.012, carry_speed: float = 0.1) -> None:
        self.task = task
        self.closing = 0
        self.hover, self.close_at, self.carry_speed = hover, close_at, carry_speed

    def __call__(self, s: SceneState) -> np.ndarray:
        t = self.task
        g = np.asarray(s.position("gripper"))
        r = np.asarray(s.position(t.reach))

        def to(p: np.ndarray) -> np.ndarray:
            return np.clip((p - g) * 10.0, -1, 1)

        if t.goal_measure is not None:  # door: reach the handle, then pull it toward the robot
            if np.linalg.norm(g - r) > t.near:
                return np.append(to(r), -1.0)
            return np.append(to(r + np.array([0.05, 0.05, 0.0])), 1.0)
        if s.grasped or self.closing:
            self.closing += 1
            if self.closing < 6:
                return np.array([0.0, 0.0, 0.0, 1.0])
            if t.carry and t.goal:
                carried = np.asarray(s.position(t.carry))
                delta = np.asarray(s.position(t.goal)) - carried
                if t.release and np.linalg.norm(delta) < 0.02:
                    return np.array([0.0, 0.0, 0.0, -1.0])
                clearance = s.measures.get(CLEARANCE)
                goal_below = clearance is not None and s.position(t.goal)[2] < clearance
                if goal_below and np.linalg.norm(delta[:2]) > 0.005:  # over the obstacle, then down onto it
                    up = clearance - carried[2]
                    delta = np.array([0.0, 0.0, up]) if up > 0.01 else np.append(delta[:2], up)
                elif clearance is not None and carried[2] < clearance - 0.02:  # up over the walls first
                    delta = np.array([0.0, 0.0, clearance - carried[2]])
                # slowly (carry_speed), so that the carrying phase spans several judged windows
                return np.append(np.clip(delta * 10.0, -1, 1) * self.carry_speed, 1.0)
            return np.array([0.0, 0.0, 0.1, 1.0])
        if np.linalg.norm(g - r) < self.close_at:
            self.closing = 1
            return np.array([0.0, 0.0, 0.0, 1.0])
        if np.linalg.norm(g[:2] - r[:2]) > 0.01:
            return np.append(to(r + np.array([0.0, 0.0, self.hover])), -1.0)
        return np.append(to(r), -1.0)


def solver_options(task: TaskSpec) -> tuple[dict[str, float], int]:
    """The task's :class:`ScriptedSolver` keyword arguments and episode length (default 60).

    From :data:`SOLVER_OPTIONS`.
    """
    options = dict(SOLVER_OPTIONS.get(task.name, {}))
    return options, int(options.pop("horizon", 60))


def collect(task: TaskSpec, episodes: int, seed: int, k: int = 4, horizon: int | None = None) -> list[dict[str, Any]]:
    """Roll out scripted, perturbed and random behaviour; record every k-step window (unlabelled: :func:`label`).

    ``horizon``: steps per episode (default 60, or the task's in :data:`SOLVER_OPTIONS`).
    """
    from lafite_core.envs.panda_env import PandaTaskEnv

    options, default = solver_options(task)
    horizon = default if horizon is None else horizon
    env = PandaTaskEnv(task, horizon=horizon)
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    try:
        for ep in range(episodes):
            behaviour = BEHAVIOURS[ep % len(BEHAVIOURS)]
            solver = ScriptedSolver(task, **options)
            _, info = env.reset(seed=seed + ep)
            scene = before = info["scene"]
            actions: list[list[float]] = []
            backwards = False
            for step in range(horizon):
                a = solver(scene)
                if step % k == 0:
                    backwards = behaviour == "reversed" and rng.random() < REVERSED
                if behaviour == "random" or (behaviour == "perturbed" and rng.random() < 0.4):
                    a = rng.uniform(-1, 1, 4)
                elif backwards:
                    a = np.concatenate([-a[:3], a[3:]])  # the motion backwards, the gripper as scripted
                _, _, term, trunc, info = env.step(a.astype(np.float32))
                scene = info["scene"]
                actions.append([round(float(x), 3) for x in a])
                if (step + 1) % k == 0 or term or trunc:
                    rows.append(
                        {
                            "task": task.name,
                            "behaviour": behaviour,
                            "episode": ep,
                            "step": step + 1,
                            "phase": task.phase(before),
                            "before": before.to_dict(),
                            "after": scene.to_dict(),
                            "actions": actions,
                        }
                    )
                    before, actions = scene, []
                if term or trunc:
                    break
    finally:
        env.close()
    return rows


DECISIVE = 240
"""Decisive transitions of the default set: enough that a teacher with 10% mistakes and one with 20%
have 95% intervals that do not overlap (~0.90 +- 0.04 against ~0.80 +- 0.05)."""
NEUTRAL = 60
"""The oracle's neutral transitions kept beside them (how often a teacher signs what the oracle would not)."""
EPISODES = 100
"""Episodes collected for the default set, from which the balanced set is drawn."""


def balance(rows: list[dict[str, Any]], decisive: int, neutral: int, seed: int) -> list[dict[str, Any]]:
    """At most ``decisive`` decisive rows, spread evenly over (phase, verdict) cells (a cell with too
    few gives its share to the others), and ``neutral`` neutral ones; drawn with ``seed``, in
    collection order. ``decisive`` 0 keeps every row.

    Example:
        >>> rows = [{"phase": p, "oracle": o} for p in ("a", "b") for o in (1, 1, 1, -1, 0)]
        >>> [(r["phase"], r["oracle"]) for r in balance(rows, 4, 1, 0)]
        [('a', 1), ('a', -1), ('a', 0), ('b', 1), ('b', -1)]
    """
    if decisive <= 0:
        return rows
    rng = np.random.default_rng(seed)
    cells: dict[tuple[str, int], list[int]] = {}
    for i, r in enumerate(rows):
        if r["oracle"] != 0:
            cells.setdefault((r["phase"], r["oracle"]), []).append(i)
    pools = {c: list(rng.permutation(ix)) for c, ix in sorted(cells.items())}
    chosen: list[int] = []
    while len(chosen) < decisive and any(pools.values()):
        for c in pools:  # one from each cell in turn: an even spread, whatever is left
            if pools[c] and len(chosen) < decisive:
                chosen.append(int(pools[c].pop()))
    neutrals = [i for i, r in enumerate(rows) if r["oracle"] == 0]
    chosen += [int(i) for i in rng.permutation(neutrals)[:neutral]]
    return [rows[i] for i in sorted(chosen)]


def row_query(i: int, r: dict[str, Any]) -> Query:
    tr = Transition(
        SceneState.from_dict(r["before"]), SceneState.from_dict(r["after"]), tuple(tuple(a) for a in r["actions"])
    )
    return Query(i, r["step"], r["task"], tr, r.get("scene_text", ""), r["phase"])


def label(
    task: TaskSpec, rows: list[dict[str, Any]], oracle: Any, describe: Callable[[TaskSpec, Transition], str]
) -> list[dict[str, Any]]:
    """``rows`` with today's scene text (``describe``: the ``describe_scene`` hook) and today's oracle
    label (``oracle``: the registered ``rule_oracle`` source): ``scene_text``, ``oracle``, ``reason``.

    A saved set is labelled again when it is loaded, so every source is scored on the questions and
    against the labels of the code that runs now.
    """
    out = []
    for i, r in enumerate(rows):
        tr = row_query(i, r).transition
        q = Query(i, r["step"], r["task"], tr, describe(task, tr), task.phase(tr.before))
        v = oracle.judge([q])[0]
        reason = v.text.partition(" (")[2].removesuffix(")") or v.text
        out.append({**r, "phase": q.phase, "oracle": v.score, "reason": reason, "scene_text": q.scene_text})
    return out
