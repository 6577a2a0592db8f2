"""Corrective advice: what to do, not only whether it was good (``feedback.advice``).

A teacher's :class:`~lafite_core.values.Verdict` may carry advice, one sign per action axis in
world axes ``(dx, dy, dz, gripper)`` (each -1, 0, +1; gripper +1 closes, as the Panda's action
does), about the actions from the queried state on until the env's next query. With
``feedback.advice: reward`` each of those actions earns ``advice_weight *`` :func:`agreement`
with it, beside the verdict's reward (a term any learner gets, the wrappers' included). With
``feedback.advice: loss`` the ppo learner adds a pass after each of rsl-rl's updates that pulls the
policy's mean action toward the corrected action on the advised states (D-COACH: the action taken
plus ``advice_step`` along each advised axis, :func:`~lafite_core.training.ppo.advice_loss`),
weighted by ``advice_weight``, which anneals linearly to 0 over the run.

:func:`advise` is the advice the rule oracle gives from privileged state: toward the current
phase's target (the object to reach, fingers open; onto it and close; up; over the goal; open to
release), nothing where the state does not say (a door's opening direction, a solved task).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from lafite_core.envs.tasks import TaskSpec
    from lafite_core.feedback.track import EnvTrack
    from lafite_core.values import SceneState

AXES = ("dx", "dy", "dz", "gripper")
ADVICE_MODES = ("off", "reward", "loss")
"""``feedback.advice``: advice off (the default: no teacher is asked for it), a reward term, or the
ppo learner's auxiliary loss."""
DEADBAND = 0.01
"""Metres under which an axis is already where it should be (its advice is 0)."""
LIFT_ABOVE = 0.05
"""How far above the goal a carried object is brought before it moves over it (metres)."""

Advice = tuple[int, int, int, int]


def _toward(frm: Sequence[float], to: Sequence[float]) -> list[int]:
    d = np.asarray(to, dtype=float) - np.asarray(frm, dtype=float)
    return [0 if abs(v) < DEADBAND else int(np.sign(v)) for v in d]


def advise(task: TaskSpec, scene: SceneState) -> Advice | None:
    """The direction toward ``scene``'s phase target on ``task``, or ``None`` where there is none.

    Example:
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> from lafite_core.values import SceneState
        >>> s = SceneState(objects={"gripper": (0.1, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> advise(BUILTIN_TASKS["lift"], s)  # approach: toward the cube (-x, down), fingers open
        (-1, 0, -1, -1)
    """
    phase = task.phase(scene)
    if phase == "done":
        return None
    index = task.phases.index(phase)
    gripper = scene.position("gripper")
    if index == 0:  # approach: to the object, fingers open
        return (*_toward(gripper, scene.position(task.reach)), -1)  # type: ignore[return-value]
    if index == 1:  # grasp: onto it, and close
        return (*_toward(gripper, scene.position(task.reach)), 1)  # type: ignore[return-value]
    if task.goal_measure is not None:
        return None  # e.g. a door: which way it opens is not in the scene
    if not task.release or task.carry is None or task.goal is None:
        return (0, 0, 1, 1)  # lift: up, holding
    if phase == task.phases[-1]:
        return (0, 0, 0, -1)  # over the goal: let go
    carried, goal = scene.position(task.carry), scene.position(task.goal)
    dx, dy, dz = _toward(carried, goal)
    if not (dx or dy):
        return (0, 0, dz, 1)  # over the goal: down onto it
    if carried[2] < goal[2] + LIFT_ABOVE - DEADBAND:
        return (0, 0, 1, 1)  # up first, then over
    return (dx, dy, 0, 1)


def agreement(action: Sequence[float], advice: Sequence[int]) -> float:
    """How far ``action`` follows ``advice``: the mean over the advised axes of ``sign * action``
    (each action clipped to [-1, 1]); in [-1, 1], 0 when nothing is advised.

    Example:
        >>> agreement([0.5, -1.0, 0.0, 1.0], [1, 0, -1, 1])  # (0.5 + 0 + 1) / 3
        0.5
    """
    a = np.clip(np.asarray(action, dtype=float)[: len(AXES)], -1.0, 1.0)
    s = np.asarray(advice, dtype=float)
    advised = s != 0
    return float((a[advised] * s[advised]).mean()) if advised.any() else 0.0


def advice_terms(
    tracks: Sequence[EnvTrack], actions: np.ndarray, mode: str, weight: float
) -> tuple[np.ndarray | None, np.ndarray]:
    """Per env, the reward term of this step's action (``mode`` ``reward``: ``weight *``
    :func:`agreement` with the advice it followed; ``None`` otherwise) and that advice, the last
    query's (``(num_envs, 4)``, zeros where there is none).

    Example:
        >>> from lafite_core.feedback.track import EnvTrack
        >>> t = EnvTrack(advice=(1, 0, -1, 1))
        >>> reward, dirs = advice_terms([t, EnvTrack()], np.array([[0.5, -1, 0, 1], [1, 1, 1, 1]]), "reward", 0.1)
        >>> [round(float(r), 3) for r in reward], dirs.tolist()
        ([0.05, 0.0], [[1.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    """
    dirs = np.array([t.advice if t.advice is not None else (0, 0, 0, 0) for t in tracks], dtype=np.float32)
    if mode != "reward":
        return None, dirs
    return np.array([weight * agreement(a, d) for a, d in zip(actions, dirs, strict=True)], dtype=np.float32), dirs


ADVICE_PROMPT = (
    'After your verdict, on a new line starting with "next:", say what the robot should do from the '
    "current state on, in the scene's world axes and nothing else: +x or -x, +y or -y, up or down "
    "(+z / -z), open or close for the gripper; name only the axes that should move, e.g. "
    '"next: +x, down, close".'
)
"""What the evaluator prompt adds when a run uses advice (``feedback.advice`` not ``off``)."""

_AXIS_SIGN = re.compile(r"(?<![a-z])([+-])\s*([xyz])\b|(?<![a-z])([xyz])\s*([+-])(?![\w])")
_WORDS = {
    2: {+1: r"\b(up|upward|upwards|raise|lift)\b", -1: r"\b(down|downward|downwards|lower|descend)\b"},
    3: {+1: r"\b(close|grasp|grip|grab|pinch)\b", -1: r"\b(open|release|let go)\b"},
}
_CHANGE = re.compile(r"\b(increase|decrease|raise|lower)\s+(?:the\s+)?([xyz])\b")
_AMBIGUOUS = re.compile(r"\b(left|right|forward|forwards|backward|backwards|back|not|don't|dont|never|no|or)\b")


def parse_advice(text: str) -> Advice | None:
    """The advice in a reply's ``next:`` line, or ``None`` when there is none or it is ambiguous
    (an axis named both ways, a negation, a direction that depends on the viewer), never a guess.

    Example:
        >>> parse_advice("good move\\nnext: +x, down, close the gripper")
        (1, 0, -1, 1)
        >>> parse_advice("bad move. next: move left") is None  # whose left?
        True
    """
    m = re.search(r"\bnext\s*:\s*(.+)", text, flags=re.IGNORECASE | re.DOTALL)
    if m is None:
        return None
    part = m.group(1).strip().lower()
    if _AMBIGUOUS.search(part):
        return None
    signs: list[set[int]] = [set(), set(), set(), set()]
    for sign, axis, axis2, sign2 in _AXIS_SIGN.findall(part):
        signs["xyz".index(axis or axis2)].add(1 if (sign or sign2) == "+" else -1)
    for verb, axis in _CHANGE.findall(part):
        signs["xyz".index(axis)].add(1 if verb in ("increase", "raise") else -1)
    words = _CHANGE.sub(" ", part)
    for i, ways in _WORDS.items():
        for s, pattern in ways.items():
            if re.search(pattern, words):
                signs[i].add(s)
    if any(len(s) > 1 for s in signs) or not any(signs):
        return None
    return tuple(next(iter(s)) if s else 0 for s in signs)  # type: ignore[return-value]
