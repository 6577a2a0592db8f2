"""The teaching rules: one source of truth for the oracle, the scene text and the LLM's prompt.

A motion (a :class:`~lafite_core.values.Transition` from the reference state to now) is judged in
two steps:

* :func:`measure` reads from the scenes the :class:`Facts` the rules use: the phase at the
  reference state, events (solved, grasped, grasp lost, fingers closed off the object's axis,
  knocked over) and the distances that should shrink, before and after.
* :func:`decide` applies the rules, in order, with the task's :class:`Rules` thresholds, to those
  facts: the first rule that applies gives +1, -1 or 0 (too little progress to tell).

The rule oracle is ``decide(task, measure(task, transition))``. The scene text states the same
facts in words (:func:`lafite_core.feedback.rule_text.format_facts`) and the evaluator prompt states
the same rules with the same thresholds (:func:`lafite_core.feedback.rule_text.rules_prompt`), so a
judge that reads only the text can give the oracle's verdicts (``text_rules``), and changing
``feedback.rules.move`` changes all three.

By the phase of the reference state:

* approach: +1 if the gripper got ``move`` metres closer to the object to reach, -1 if farther.
  Where the object's top is known and ``from_above`` allows (PickPlaceCan's ``can_top_z`` by
  default; Lift's and Stack's cubes with ``from_above: true``), "closer" is along the way in
  from above, fingers open (:func:`reach_distance`). Where the scene reports the top, knocking
  the object over is -1.
* grasp (at the object, not holding it): +1 for grasping it or closing the gripper on it
  (with ``grasp_xy``, a grasp more than ``grasp_xy`` off the object's axis, at an edge, is 0),
  -1 for opening it again; moving ``near_move`` (default ``move``) metres toward its centre is +1,
  away -1; leaving it is -1.
* lift / transport / place (holding it): +1 if the carried object got ``move`` metres closer
  to its goal, -1 if farther; losing the grasp away from the goal is -1, releasing it over the
  goal +1. Where the scene reports a ``clearance_z``, "closer" is along the way over the obstacles
  (:meth:`TaskSpec.carry_distance <lafite_core.envs.tasks.TaskSpec.carry_distance>`).
* door (a measure instead of a goal): +1 if the door angle grew by ``angle`` radians, -1 if it
  shrank; otherwise the approach and grasp rules on the handle.
* solving the task is always +1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from lafite_core.options import BOUNDS, check_fields, option
from lafite_core.values import SceneState, Transition

if TYPE_CHECKING:
    from lafite_core.envs.tasks import TaskSpec


@dataclass(frozen=True)
class Rules:
    """The thresholds of the teaching rules (``feedback.rules``; a task may set its own defaults).

    Attributes:
        move: metres of progress that count as a move (default 2 cm). Under the anchored
            reference every +1 needs ``move`` of fresh progress, so an episode's approach pays
            about distance / ``move`` verdicts however it is paced, but at most one per query:
            the policy that collects them all creeps at ``move`` per query. Too small a ``move``
            makes that creep use up the episode before the grasp (docs/results.md, "Learning":
            "The approach threshold").
        near: metres under which the gripper is at the object (default: the task's ``near``).
        angle: radians of door opening that count as progress.
        close_xy: judge where the fingers close (``None``: not judged): when they close past
            :data:`CLOSING` within :data:`CLOSE_NEAR` of the object to reach without grasping
            it, -1 if the gripper is more than ``close_xy`` metres off the object's vertical axis.
        events_once: pay each kind of good event (grasping the object, closing the gripper at
            it, releasing it at the goal) once per episode (the rule oracle keeps the count; a
            judge that reads one motion at a time cannot). Bad events always count.
        near_move: metres of progress toward the object's centre that count inside ``near``
            (``None``: ``move``).
        from_above: judge the approach as the way in from above, fingers open
            (:func:`reach_distance`): ``None`` (default) where the scene reports the top of the
            object to reach (``<reach>_top_z``: PickPlaceCan), ``True`` also from the task's
            :attr:`TaskSpec.top <lafite_core.envs.tasks.TaskSpec.top>` (Lift, Stack: a gripper that
            comes down beside the cube and pushes it is not approaching it), ``False`` never (the
            straight line).
        grasp_xy: judge where the object is grasped (``None``: every grasp is +1): a grasp with the
            gripper more than ``grasp_xy`` metres off the object's vertical axis is 0, too little to
            tell. The fingers then pinch an edge, which the carry loses (docs/results.md: Stack's
            SAC grasped cubeA 2 cm off its axis with the fingers 2 cm apart, and lost most of its
            grasps; Lift's learned grasps are 0.7 cm off with the fingers around the cube). Under
            the anchored reference a 0 leaves the reference state before the grasp, so carrying
            an edge grasp is not paid either: the motion stays "grasped ... off its axis" (0)
            until the grip is centred (+1, then the carry rules) or lost. Tasks whose object is
            not grasped around a vertical axis (Door's handle, the nut's) refuse it.
    """

    move: float = option(0.02, gt=0)
    near: float | None = option(None, gt=0)
    angle: float = option(0.02, gt=0)
    close_xy: float | None = option(None, gt=0)
    events_once: bool = option(False)
    near_move: float | None = option(None, gt=0)
    from_above: bool | None = option(None)
    grasp_xy: float | None = option(None, gt=0)

    def __post_init__(self) -> None:
        check_fields(self, "feedback.rules", BOUNDS)


RULE_KEYS = ("move", "near", "angle", "close_xy", "events_once", "near_move", "from_above", "grasp_xy")
"""The fields of :class:`Rules` (``feedback.rules`` keys)."""

EVENT = 1.0
"""Progress of a discrete event (1 m: far above any threshold)."""
CLOSING = 0.055
"""Finger opening (m) whose crossing counts as closing the fingers (a Lift cube is ~4 cm wide)."""
CLOSE_NEAR = 0.06
"""Metres from the object to reach within which closing the fingers is judged by ``close_xy``."""
TIPPED = 0.01
"""Metres: a drop of the top of the object to reach (``<reach>_top_z``) that means it fell over."""


@dataclass(frozen=True)
class Facts:
    """What the rules read of one motion (before = the reference state, after = now).

    Pairs are ``(before, after)``; distances in metres.
    """

    phase: str
    """The phase of the reference state (:meth:`TaskSpec.phase <lafite_core.envs.tasks.TaskSpec.phase>`)."""
    solved: bool
    """The task became solved in this motion."""
    reach: tuple[float, float]
    """Straight-line distance gripper -> the object to reach."""
    at_reach: tuple[bool, bool]
    """Gripper within ``near`` of the object to reach."""
    grasped: tuple[bool, bool]
    closed: tuple[bool, bool]
    """The gripper command is close."""
    way: tuple[float, float] | None = None
    """The way in to the object (:func:`reach_distance`) where it is not the straight line."""
    measure: tuple[float, float] | None = None
    """The task's ``goal_measure`` (door angle, radians)."""
    carry: tuple[float, float] | None = None
    """The carried object's distance to its goal along its way, when held at the reference state."""
    at_goal: bool | None = None
    """The carried object was over its goal at the reference state (tasks that release it)."""
    closed_off_axis: float | None = None
    """The fingers closed near the object without grasping it this many metres off its axis."""
    tipped: bool = False
    """The object to reach was knocked over."""
    grasped_off_axis: float | None = None
    """It became grasped this many metres off its axis (measured where ``grasp_xy`` judges it)."""


def near_of(task: TaskSpec) -> float:
    """The distance under which the gripper is at the object: ``rules.near``, else the task's ``near``."""
    return task.rules.near if task.rules.near is not None else task.near


def axis_offset(task: TaskSpec, scene: SceneState) -> float:
    """Metres of the gripper off the vertical axis of the object to reach (horizontal distance)."""
    g, r = scene.position("gripper"), scene.position(task.reach)
    return math.hypot(g[0] - r[0], g[1] - r[1])


def measure(task: TaskSpec, tr: Transition) -> Facts:
    """The :class:`Facts` of ``tr`` on ``task``, from its scenes (privileged state)."""
    a, b = tr.before, tr.after
    near = near_of(task)
    da, db = a.distance("gripper", task.reach), b.distance("gripper", task.reach)
    top = f"{task.reach}_top_z"
    tops = (top_of(task, a), top_of(task, b))
    way = None
    if tops[0] is not None and tops[1] is not None:
        way = (reach_distance(task, a), reach_distance(task, b))
    off = None
    if task.grasp and not b.grasped and a.gripper_opening >= CLOSING > b.gripper_opening and db <= CLOSE_NEAR:
        off = axis_offset(task, b)
    held = None
    if task.grasp and task.rules.grasp_xy is not None and b.grasped and not a.grasped:
        held = axis_offset(task, b)
    m = task.goal_measure
    return Facts(
        phase=task.phase(a),
        solved=b.success and not a.success,
        reach=(da, db),
        at_reach=(da <= near, db <= near),
        grasped=(a.grasped, b.grasped),
        closed=(a.gripper_closed, b.gripper_closed),
        way=way,
        measure=(a.measures[m], b.measures[m]) if m is not None else None,
        carry=(task.carry_distance(a), task.carry_distance(b)) if a.grasped and task.carry else None,
        at_goal=task.at_goal(a) if task.release and task.carry else None,
        closed_off_axis=off,
        # a reported top (a can's, lying or standing) can fall, however the approach is judged; a
        # cube's (its centre + TaskSpec.top) drops only as it lands from where robosuite spawned it
        tipped=top in a.measures and top in b.measures and a.measures[top] - b.measures[top] > TIPPED,
        grasped_off_axis=held,
    )


def _sign(progress: float, threshold: float) -> int:
    return 1 if progress > threshold else (-1 if progress < -threshold else 0)


def decide(task: TaskSpec, f: Facts) -> tuple[int, str, float]:
    """The rules on ``f``: ``(score, reason, signed progress)``; the first rule that applies decides.

    Events (solving, grasping, losing the grasp, closing or opening the gripper at the object)
    have progress ``EVENT`` times their sign.
    """
    r = task.rules
    if f.solved:
        return 1, "task solved", EVENT
    reach_progress = f.reach[0] - f.reach[1]
    if task.goal_measure is not None and f.measure is not None:
        dm = f.measure[1] - f.measure[0]
        s = _sign(dm, r.angle)
        if s:
            return s, f"{task.goal_measure} {'grew' if s > 0 else 'shrank'} by {abs(dm):.3f}", dm
        if f.at_reach[0] and f.at_reach[1] and not task.grasp:
            return 0, f"at {task.reach}, no change", dm
    if f.grasped[0] and not f.grasped[1]:
        if task.release and f.at_goal:
            return 1, f"released {task.carry} at the goal", EVENT
        return -1, f"lost the grasp of {task.reach}", -EVENT
    if f.grasped[1] and not f.grasped[0]:
        if r.grasp_xy is not None and f.grasped_off_axis is not None and f.grasped_off_axis > r.grasp_xy:
            return 0, f"grasp: grasped {task.reach} {f.grasped_off_axis * 100:.1f} cm off its axis (an edge)", 0.0
        return 1, f"grasped {task.reach}", EVENT
    if f.carry is not None:
        s = _sign(f.carry[0] - f.carry[1], r.move)
        word = {1: "closer to", -1: "farther from", 0: "no progress toward"}[s]
        progress = f.carry[0] - f.carry[1]
        return s, f"{f.phase}: {task.carry} {abs(progress) * 100:.1f} cm {word} {task.goal}", progress
    if r.close_xy is not None and f.closed_off_axis is not None and f.closed_off_axis > r.close_xy:
        return -1, f"grasp: closed the fingers {f.closed_off_axis * 100:.1f} cm off {task.reach}'s axis", -EVENT
    if f.tipped:
        return -1, f"knocked {task.reach} over", -EVENT
    if f.at_reach[0]:
        if not f.at_reach[1] and reach_progress < -r.move:
            return -1, f"grasp: moved away from {task.reach}", reach_progress
        if task.grasp and f.closed[1] and not f.closed[0]:
            return 1, f"grasp: closed the gripper at {task.reach}", EVENT
        if task.grasp and f.closed[0] and not f.closed[1]:
            return -1, f"grasp: opened the gripper at {task.reach}", -EVENT
        s = _sign(reach_progress, r.near_move if r.near_move is not None else r.move)
        if s:
            word = "closer to" if s > 0 else "farther from"
            return s, f"grasp: gripper {abs(reach_progress) * 100:.1f} cm {word} {task.reach}", reach_progress
        return 0, f"grasp: at {task.reach}, no change", 0.0
    way = f.way or f.reach
    progress = way[0] - way[1]
    s = _sign(progress, r.move)
    word = {1: "closer to", -1: "farther from", 0: "no progress toward"}[s]
    from_above = ", from above with the fingers open" if f.way is not None else ""
    return s, f"approach: gripper {abs(progress) * 100:.1f} cm {word} {task.reach}{from_above}", progress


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


def top_of(task: TaskSpec, scene: SceneState) -> float | None:
    """The height of the top of the object to reach, where the approach is judged from above.

    ``None`` (the straight line) unless ``rules.from_above`` allows: the scene's ``<reach>_top_z``
    where it reports one, else (with ``from_above: true``) the object's centre plus the task's
    :attr:`~lafite_core.envs.tasks.TaskSpec.top`.
    """
    if task.rules.from_above is False:
        return None
    top = scene.measures.get(f"{task.reach}_top_z")
    if top is not None:
        return top
    if task.rules.from_above and task.top is not None:
        return scene.position(task.reach)[2] + task.top
    return None


def reach_distance(task: TaskSpec, scene: SceneState) -> float:
    """How far the gripper is from the object to reach, for the approach rule (m).

    The straight line, unless the object's top is known (:func:`top_of`: ``<reach>_top_z``, e.g.
    ``can_top_z``, or ``from_above: true`` on a task with a ``top``): then the way in from above.
    With the fingers open (:data:`OPEN`) and within :data:`COLUMN` of the object's axis
    (:data:`RADIUS` once below its top), the straight line to it; otherwise the way to the point
    :data:`HOVER` above its top and down from there (blended over :data:`EDGE` and :data:`SHUT`),
    plus :data:`FINGERS` times the finger opening still missing. Coming down beside the object, or
    onto it with the fingers closed, is then moving away; opening the fingers on the way is progress
    (docs/teachers.md says what each term fixed).
    """
    top = top_of(task, scene)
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
