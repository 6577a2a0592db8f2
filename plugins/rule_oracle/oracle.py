"""The rule oracle's rules: one function, :func:`judge_transition`, for every task.

By the phase of the reference state:

* approach: +1 if the gripper got ``move`` metres closer to the object to reach, -1 if farther.
  Where the scene reports the object's top (PickPlaceCan's ``can_top_z``), "closer" is along
  the way in from above, fingers open (:func:`reach_distance`), and knocking it over is -1.
* grasp (at the object, not holding it): +1 for grasping it or closing the gripper on it,
  -1 for opening it again; moving ``move`` metres toward its centre is +1, away -1 (the
  fingers close on a Lift cube only within ~2 cm of its centre, inside ``near``).
* lift / transport / place (holding it): +1 if the carried object got ``move`` metres closer
  to its goal, -1 if farther; losing the grasp away from the goal is -1. Where the scene reports
  a ``clearance_z`` (PickPlaceCan's bin walls, Stack's cubeB, the nut's peg), "closer" is along
  the way over them (:meth:`TaskSpec.carry_distance <lafite_core.envs.tasks.TaskSpec.carry_distance>`).
* door (a measure instead of a goal): +1 if the door angle grew by ``angle`` radians, -1 if it
  shrank; otherwise the approach and grasp rules on the handle (the door opens only when the
  fingers hold the handle: pushing the door's edge moves nothing).
* solving the task is always +1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.options import BOUNDS, check_fields, declare_options, option
from lafite_core.values import Query, SceneState, Transition, Verdict
from lafite_rule_oracle.noise import Noise


@dataclass(frozen=True)
class Thresholds:
    """Oracle thresholds.

    Attributes:
        move: metres of progress that count as a move (default 2 cm). Under the anchored
            reference every +1 needs ``move`` of fresh progress, so an episode's approach pays
            about distance / ``move`` verdicts however it is paced, but at most one per query:
            the policy that collects them all creeps at ``move`` per query. With 5 mm that creep
            (1.25 mm a step at k = 4) spent the whole 100-step episode reaching the cube and
            PPO never found the grasp on 2 of 3 seeds; 2 cm lets it arrive in ~40 steps.
        near: metres under which the gripper is at the object (default: the task's ``near``).
        angle: radians of door opening that count as progress.
        close_xy: judge where the fingers close (``None``: not judged): when they close past
            :data:`CLOSING` within :data:`CLOSE_NEAR` of the object to reach without grasping
            it, -1 if the gripper is more than ``close_xy`` metres off the object's vertical
            axis (otherwise the other rules judge the closing). On Lift the fingers pinch the
            cube's edge or miss it from ~2 cm off its axis: 27 of the 28 failed evaluation
            episodes of a 72% policy closed 2-3 cm off it (1.5 cm in successes), and no rule
            said so (the grasp rules fire only inside ``near``, and that policy closes from
            4 cm). A first version also paid +1 for closing within ``0.75 * close_xy``, also
            outside ``near`` where reopening costs nothing: a cycle (docs/results.md).

        events_once: pay each kind of good event (grasping the object, closing the gripper at
            it, releasing it at the goal) once per episode, as the anchored reference pays each
            bit of progress once. Unpaid, grasping and dropping the object (or closing and
            reopening the gripper) is a +1 / -1 cycle that discounting makes pay, since the +1
            comes first: policies learned such cycles instead of the lift. Bad events (losing
            the grasp, reopening) always count. On Lift it lifted two seeds from 74% and 71% to
            87% and 95% but left the third at 0% (docs/results.md, "Events that pay once").
        near_move: metres of progress toward the object's centre that count inside ``near``
            (``None``: ``move``). With ``move`` 2 cm and Lift's ``near`` 3 cm, centring inside
            ``near`` almost never pays: the only signals there are the grasp events, and a
            policy learns to close wherever inside ``near`` it arrives, 2-3 cm off the cube's
            axis, where the fingers pinch its edge or miss. A finer threshold there pays each
            bit of fresh centring once (about ``near`` / ``near_move`` verdicts an episode) and
            takes it back when the gripper leaves, the same symmetric rule as the approach.
    """

    move: float = option(0.02, gt=0)
    near: float | None = option(None, gt=0)
    angle: float = option(0.02, gt=0)
    close_xy: float | None = option(None, gt=0)
    events_once: bool = option(False)
    near_move: float | None = option(None, gt=0)

    def __post_init__(self) -> None:
        check_fields(self, "feedback.options", BOUNDS)


EVENT = 1.0
"""Progress of a discrete event (1 m: far above any threshold)."""


def _sign(progress: float, threshold: float) -> int:
    return 1 if progress > threshold else (-1 if progress < -threshold else 0)


def judge_transition(task: TaskSpec, tr: Transition, th: Thresholds = Thresholds()) -> tuple[int, str]:
    """Judge ``tr`` on ``task``: returns (score, reason).

    Example:
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> from lafite_core.values import SceneState, Transition
        >>> a = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> b = SceneState(objects={"gripper": (0, 0, 0.95), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> judge_transition(BUILTIN_TASKS["lift"], Transition(a, b))
        (1, 'approach: gripper 5.0 cm closer to cube')
    """
    score, reason, _ = assess(task, tr, th)
    return score, reason


def assess(task: TaskSpec, tr: Transition, th: Thresholds = Thresholds()) -> tuple[int, str, float]:
    """:func:`judge_transition` plus the signed progress it judged (metres, or radians for a door).

    Events (solving, grasping, losing the grasp, closing or opening the gripper at the object)
    have progress ``EVENT`` times their sign: decisive for every noise model.
    """
    a, b = tr.before, tr.after
    near = th.near if th.near is not None else task.near
    if b.success and not a.success:
        return 1, "task solved", EVENT
    da, db = a.distance("gripper", task.reach), b.distance("gripper", task.reach)
    reach_progress = da - db
    if task.goal_measure is not None:
        dm = b.measures[task.goal_measure] - a.measures[task.goal_measure]
        s = _sign(dm, th.angle)
        if s:
            return s, f"{task.goal_measure} {'grew' if s > 0 else 'shrank'} by {abs(dm):.3f}", dm
        if da <= near and db <= near and not task.grasp:
            return 0, f"at {task.reach}, no change", dm
    if a.grasped and not b.grasped:
        if task.release and task.carry and task.goal and task.at_goal(a):
            return 1, f"released {task.carry} at the goal", EVENT
        return -1, f"lost the grasp of {task.reach}", -EVENT
    if b.grasped and not a.grasped:
        return 1, f"grasped {task.reach}", EVENT
    if a.grasped:
        assert task.carry and task.goal
        ca, cb = task.carry_distance(a), task.carry_distance(b)
        s = _sign(ca - cb, th.move)
        word = {1: "closer to", -1: "farther from", 0: "no progress toward"}[s]
        return s, f"{task.phase(a)}: {task.carry} {abs(ca - cb) * 100:.1f} cm {word} {task.goal}", ca - cb
    closing = _closing(task, tr, th)
    if closing is not None:
        return closing
    top = f"{task.reach}_top_z"
    if top in a.measures and top in b.measures and a.measures[top] - b.measures[top] > TIPPED:
        return -1, f"knocked {task.reach} over", -EVENT
    if da <= near:
        if db > near and reach_progress < -th.move:
            return -1, f"grasp: moved away from {task.reach}", reach_progress
        if task.grasp and b.gripper_closed and not a.gripper_closed:
            return 1, f"grasp: closed the gripper at {task.reach}", EVENT
        if task.grasp and a.gripper_closed and not b.gripper_closed:
            return -1, f"grasp: opened the gripper at {task.reach}", -EVENT
        s = _sign(reach_progress, th.near_move if th.near_move is not None else th.move)
        if s:
            word = "closer to" if s > 0 else "farther from"
            return s, f"grasp: gripper {abs(reach_progress) * 100:.1f} cm {word} {task.reach}", reach_progress
        return 0, f"grasp: at {task.reach}, no change", 0.0
    progress = reach_distance(task, a) - reach_distance(task, b)
    s = _sign(progress, th.move)
    way = ", from above with the fingers open" if top in a.measures else ""
    return s, _approach_reason(s, progress, task.reach) + way, progress


CLOSING = 0.055
"""Finger opening (m) whose crossing counts as closing the fingers (a Lift cube is ~4 cm wide)."""
CLOSE_NEAR = 0.06
"""Metres from the object to reach within which closing the fingers is judged by ``close_xy``."""


def _closing(task: TaskSpec, tr: Transition, th: Thresholds) -> tuple[int, str, float] | None:
    """The ``close_xy`` rule: closing the fingers off the object's axis, near it, is -1."""
    a, b = tr.before, tr.after
    if th.close_xy is None or not task.grasp or b.grasped:
        return None
    if not (a.gripper_opening >= CLOSING > b.gripper_opening) or b.distance("gripper", task.reach) > CLOSE_NEAR:
        return None
    g, r = b.position("gripper"), b.position(task.reach)
    off = math.hypot(g[0] - r[0], g[1] - r[1])
    if off > th.close_xy:
        return -1, f"grasp: closed the fingers {off * 100:.1f} cm off {task.reach}'s axis", -EVENT
    return None


HOVER = 0.03
"""Metres above the top of the object to reach (``<reach>_top_z``) of the point the gripper
comes down from (PickPlaceCan: the fingertips are ~0.5 cm below the grip site)."""
COLUMN = 0.015
"""Metres off the object's axis within which the open fingers come down around it (PickPlaceCan:
they straddle the can up to 1.5 cm off across the fingers, not at 2 cm)."""
RADIUS = 0.025
"""Metres: the object's radius (the can's), the column's width once the grip site is below its top."""
OPEN = 0.07
"""Finger opening (m) that counts as open enough to come down around the object (the can is 5 cm
wide; fully open is ~0.08)."""
EDGE = 0.01
"""Metres past :data:`COLUMN` over which the way down turns into the way around (no cliff at the
column's edge: a jittery policy coming down the middle is not judged by its worst step)."""
SHUT = 0.02
"""Metres of finger opening short of :data:`OPEN` over which the way down turns into the way around."""
FINGERS = 0.5
"""Metres of approach per metre of finger opening still missing to :data:`OPEN` (fully closed
to open: 3.5 cm, a good move)."""
TIPPED = 0.01
"""Metres: a drop of the top of the object to reach (``<reach>_top_z``) that means it fell over."""


def reach_distance(task: TaskSpec, scene: SceneState) -> float:
    """How far the gripper is from the object to reach, for the approach rule (m).

    The straight line, unless the scene reports the object's top (``<reach>_top_z``, e.g.
    ``can_top_z``): then the way in from above. With the fingers open (:data:`OPEN`) and within
    :data:`COLUMN` of the object's axis (:data:`RADIUS` once below its top), the straight line to
    it; otherwise the way to the point :data:`HOVER` above its top and down from there (blended
    over :data:`EDGE` and :data:`SHUT`), plus :data:`FINGERS` times the finger opening still
    missing. Coming down beside the object, or onto it with the fingers closed, is then moving
    away; opening the fingers on the way is progress.

    Along the straight line, a gripper from its start came down beside the can and tipped it
    over in 4 of 10 scripted approaches, and closed fingers stopped on its lid 5 cm from its
    centre with nothing to say. Trained without the finger term (100k steps), PPO learned to
    hover over the can with the fingers closed; with it, it hovered there with them open: with a
    sharp column edge, a descent with action noise 0.6 (1.0) that reached the can 9 (8) times in
    10 got 8 (14) bad verdicts to 16 (8) good, one each time it strayed past the edge; blended
    and widened below the lid, 2 (7) to 16 (15).
    """
    top = scene.measures.get(f"{task.reach}_top_z")
    if top is None:
        return scene.distance("gripper", task.reach)
    g, r = scene.position("gripper"), scene.position(task.reach)
    above = top + HOVER
    # below the lid, a grip site over the object's footprint has the fingers around it
    column = COLUMN + (RADIUS - COLUMN) * min(1.0, max(0.0, (top - g[2]) / EDGE))
    off_axis = max(0.0, math.hypot(g[0] - r[0], g[1] - r[1]) - column)
    closed = max(0.0, OPEN - scene.gripper_opening)
    blocked = min(1.0, max(off_axis / EDGE, closed / SHUT))
    around = math.dist(g, (r[0], r[1], above)) + above - r[2]
    return (1.0 - blocked) * math.dist(g, r) + blocked * around + FINGERS * closed


def _approach_reason(s: int, progress: float, target: str) -> str:
    word = {1: "closer to", -1: "farther from", 0: "no progress toward"}[s]
    return f"approach: gripper {abs(progress) * 100:.1f} cm {word} {target}"


class RuleOracle(FeedbackSource):
    """The scripted teacher: :func:`judge_transition` on every query, optionally with noise.

    Options (``feedback.options``): ``move``, ``near``, ``angle``, ``close_xy``, ``events_once``,
    ``near_move`` (see :class:`Thresholds`) and
    the simulated-teacher noise of :class:`~lafite_rule_oracle.noise.Noise` (``mistake``,
    ``skip``, ``skip_below``, ``equal``, ``myopic``, ``stochastic``, ``delay``, ``seed``).
    """

    name = "rule_oracle"

    def __init__(self, task: TaskSpec, thresholds: Thresholds = Thresholds(), noise: Noise | None = None) -> None:
        self.task = task
        self.thresholds = thresholds
        self.noise = noise or Noise()
        self.paid: dict[int, tuple[int, set[str]]] = {}
        """Per env: (the vector step its episode started at, the good events paid in it)."""

    @staticmethod
    @declare_options((Thresholds, Noise), wording=BOUNDS)
    def from_options(task: TaskSpec, options: tuple[Thresholds, Noise], ctx: Any = None) -> RuleOracle:
        """The oracle for ``feedback.options`` (:class:`Thresholds` and :class:`Noise` fields)."""
        return RuleOracle(task, *options)

    def judge(self, queries: list[Query]) -> list[Verdict]:
        out = []
        for q in queries:
            tr = q.transition
            if self.noise.myopic and tr.previous is not None:
                tr = Transition(tr.previous, tr.after, tr.actions[-1:], tr.previous)
            score, reason, progress = assess(self.task, tr, self.thresholds)
            if self.thresholds.events_once and score == 1 and progress == EVENT and reason != "task solved":
                score, reason, progress = self._once(q, reason)
            score, reason, info = self.noise.apply(q, score, reason, progress)
            text = {1: "good move", -1: "bad move", 0: "neutral"}[score]
            out.append(Verdict(score, text=f"{text} ({reason})", source=self.name, info=info))
        return out

    def _once(self, q: Query, reason: str) -> tuple[int, str, float]:
        """``events_once``: the first good event of its kind this episode pays, a repeat is 0."""
        start = q.step - q.transition.after.step  # constant within one episode of one env
        episode, paid = self.paid.get(q.env_index, (start, set()))
        if episode != start:
            paid = set()
        self.paid[q.env_index] = (start, paid)
        kind = reason.split(" (")[0]
        if kind in paid:
            return 0, f"{kind} again (paid once per episode)", 0.0
        paid.add(kind)
        return 1, reason, EVENT

    def state_dict(self) -> dict[str, Any]:
        return {**self.noise.state_dict(), "paid": {i: [e, sorted(p)] for i, (e, p) in self.paid.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.noise.load_state_dict(state)
        self.paid = {int(i): (int(e), set(p)) for i, (e, p) in state.get("paid", {}).items()}
