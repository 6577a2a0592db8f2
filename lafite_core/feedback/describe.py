"""The default scene describer: a transition as text, with coordinates and trends in words."""

from __future__ import annotations

import math

from lafite_core.envs.tasks import CLEARANCE, TaskSpec
from lafite_core.feedback.rule_text import format_facts
from lafite_core.feedback.rules import measure
from lafite_core.values import Transition


def _fmt(p: tuple[float, float, float]) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})"


def _trend(before: float, after: float, unit_cm: bool = True, eps: float = 0.002) -> str:
    delta = after - before
    if abs(delta) < eps:
        return "unchanged"
    word = "decreased" if delta < 0 else "increased"
    return f"{word} by {abs(delta) * 100:.1f} cm" if unit_cm else f"{word} by {abs(delta):.3f}"


SETTLE_CM = 1.5
"""robosuite places objects about 1 cm above the table; they drop onto it in the first steps."""


def _settling(task: TaskSpec, transition: Transition) -> bool:
    """The carried object dropped onto the table after the episode's reset, with the gripper away
    from it: settling, not a move anyone made."""
    a, b = transition.before, transition.after
    if a.step != 0 or a.grasped or b.grasped or task.carry is None:
        return False
    drop = a.position(task.carry)[2] - b.position(task.carry)[2]
    away = min(a.distance("gripper", task.carry), b.distance("gripper", task.carry)) > 0.05
    return 0 < drop <= SETTLE_CM / 100 and away


def describe_transition(task: TaskSpec, transition: Transition) -> str:
    """Describe ``transition`` for a teacher: where things are and how they changed, then the
    rule check: what the task's rules judge, in their terms (:mod:`lafite_core.feedback.rule_text`).

    Example:
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> from lafite_core.values import SceneState, Transition
        >>> a = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> b = SceneState(objects={"gripper": (0, 0, 0.95), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)}, step=4)
        >>> print(describe_transition(BUILTIN_TASKS["lift"], Transition(a, b)).splitlines()[3])
        Distance gripper -> cube: 0.170 m -> 0.120 m (decreased by 5.0 cm).
    """
    a, b = transition.before, transition.after
    steps = b.step - a.step if b.step >= a.step else b.step
    lines = [
        f"Task: {task.description}",
        f"Step {b.step} of the episode; this motion spans {steps} step(s).",
        f"Gripper position: {_fmt(a.position('gripper'))} -> {_fmt(b.position('gripper'))} "
        f"(moved {math.dist(a.position('gripper'), b.position('gripper')) * 100:.1f} cm).",
    ]
    da, db = a.distance("gripper", task.reach), b.distance("gripper", task.reach)
    lines.append(f"Distance gripper -> {task.reach}: {da:.3f} m -> {db:.3f} m ({_trend(da, db)}).")
    clearance = b.measures.get(CLEARANCE)
    if task.carry and task.goal:
        ca, cb = task.carry_distance(a), task.carry_distance(b)
        way = "" if clearance is None else f" along the way over the obstacles (up to {clearance:.3f} m, across, down)"
        lines.append(f"Distance {task.carry} -> {task.goal}{way}: {ca:.3f} m -> {cb:.3f} m ({_trend(ca, cb)}).")
        za, zb = a.position(task.carry)[2], b.position(task.carry)[2]
        height = "rose" if zb - za > 0.002 else ("fell" if za - zb > 0.002 else "kept its height")
        if height == "fell" and _settling(task, transition):
            height = "settled onto the table after the reset, nothing touching it"
        lines.append(f"{task.carry} height: {za:.3f} m -> {zb:.3f} m ({height}, {abs(zb - za) * 100:.1f} cm).")
    for name in task.objects:
        if name not in (task.reach, task.carry, task.goal):
            lines.append(f"{name} position: {_fmt(b.position(name))}.")
    for key in sorted(b.measures):
        if key == CLEARANCE and task.carry:
            continue  # in the carry's distance line
        before = a.measures.get(key, b.measures[key])
        lines.append(f"{key}: {before:.3f} -> {b.measures[key]:.3f} ({_trend(before, b.measures[key], False, 0.005)}).")
    # the command and the fingers differ while the fingers move (a full close takes ~5 steps)
    state = "close" if b.gripper_closed else "open"
    was = "close" if a.gripper_closed else "open"
    change = f"was {was}" if state != was else "unchanged"
    wa, wb = a.gripper_opening * 100, b.gripper_opening * 100
    fingers = "closing" if wb < wa - 0.2 else ("opening" if wb > wa + 0.2 else "still")
    lines.append(f"Gripper command: {state} ({change}); fingers {wb:.1f} cm apart ({fingers}, were {wa:.1f} cm).")
    if task.grasp:
        now = "grasped" if b.grasped else "not grasped"
        if a.grasped and not b.grasped:
            now += " (grasp was lost)"
        elif b.grasped and not a.grasped:
            now += " (newly grasped)"
        lines.append(f"{task.reach}: {now}.")
    if b.success:
        lines.append("The task is solved.")
    lines.append(format_facts(task, measure(task, transition)))
    return "\n".join(lines)
