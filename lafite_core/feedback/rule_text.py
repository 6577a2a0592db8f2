"""The teaching rules in words: the scene text's *rule check* and the evaluator prompt's rule list.

Both are generated from the task's :class:`~lafite_core.feedback.rules.Rules`, so the prompt states
the thresholds the rule oracle uses and the scene text states each motion's progress in the same
terms. :func:`parse_facts` reads a rule check back: the ``text_rules`` judge decides from it alone.

Example:
    >>> from lafite_core.envs.tasks import BUILTIN_TASKS
    >>> from lafite_core.feedback.rules import measure
    >>> from lafite_core.values import SceneState, Transition
    >>> lift = BUILTIN_TASKS["lift"]
    >>> a = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    >>> b = SceneState(objects={"gripper": (0, 0, 0.95), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)}, step=4)
    >>> text = format_facts(lift, measure(lift, Transition(a, b)))
    >>> print(text.splitlines()[3])
    - gripper -> cube: 17.00 cm -> 12.00 cm (5.00000 cm closer); within 3.0 cm of cube: no -> no
    >>> parse_facts(lift, text).reach
    (0.17, 0.12)
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from lafite_core.feedback.rules import Facts, near_of

if TYPE_CHECKING:
    from lafite_core.envs.tasks import TaskSpec

HEADER = "Rule check (from the reference state to now):"
"""The first line of the rule check in every scene text."""
DIGITS = 5
"""Decimals of every number the rules compare with a threshold (changes in cm: 0.1 um). At 0.1 mm
(2 decimals) a judge reading the text parted from the oracle on ~1 query in 1,000, those within
rounding of a threshold, and one differing verdict sends PPO down another trajectory."""


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _cm(pair: tuple[float, float]) -> str:
    """``before -> after`` to 0.1 mm, and the change to 0.1 um (:data:`DIGITS`): the rules compare
    the change with their thresholds, and a judge reading it must reach the oracle's verdict."""
    d = pair[0] - pair[1]
    word = "closer" if d >= 0 else "farther"
    return f"{pair[0] * 100:.2f} cm -> {pair[1] * 100:.2f} cm ({abs(d) * 100:.{DIGITS}f} cm {word})"


def format_facts(task: TaskSpec, f: Facts) -> str:
    """The rule check of a scene text: the :class:`Facts` the rules judge, one per line."""
    near = near_of(task)
    lines = [
        HEADER,
        f"- phase at the reference state: {f.phase}",
        f"- task solved in this motion: {_yes(f.solved)}",
    ]
    if f.measure is not None:
        d = f.measure[1] - f.measure[0]
        word = "grew" if d >= 0 else "shrank"
        lines.append(
            f"- {task.goal_measure}: {f.measure[0]:.4f} -> {f.measure[1]:.4f} ({word} by {abs(d):.{DIGITS + 2}f})"
        )
    lines.append(
        f"- gripper -> {task.reach}: {_cm(f.reach)}; within {near * 100:.1f} cm of {task.reach}: "
        f"{_yes(f.at_reach[0])} -> {_yes(f.at_reach[1])}"
    )
    if f.way is not None:
        lines.append(f"- gripper's way in to {task.reach} (from above, fingers open): {_cm(f.way)}")
    if f.way is not None or f.tipped:
        lines.append(f"- {task.reach} knocked over: {_yes(f.tipped)}")
    if task.grasp:
        lines.append(f"- {task.reach} grasped: {_yes(f.grasped[0])} -> {_yes(f.grasped[1])}")
    if f.grasped_off_axis is not None:
        lines.append(f"- grasped {f.grasped_off_axis * 100:.{DIGITS}f} cm off {task.reach}'s vertical axis")
    if f.at_goal is not None:
        lines.append(f"- {task.carry} over the {task.goal} at the reference state: {_yes(f.at_goal)}")
    if f.carry is not None:
        lines.append(f"- {task.carry} -> {task.goal}: {_cm(f.carry)}")
    state = {True: "close", False: "open"}
    lines.append(f"- gripper command: {state[f.closed[0]]} -> {state[f.closed[1]]}")
    if f.closed_off_axis is not None:
        lines.append(f"- fingers closed {f.closed_off_axis * 100:.{DIGITS}f} cm off {task.reach}'s vertical axis")
    lines.append(f"- a move counts from {_thresholds(task)} of progress; less is too little to tell")
    return "\n".join(lines)


def _thresholds(task: TaskSpec) -> str:
    r = task.rules
    text = _cm_of(r.move)
    if r.near_move is not None and r.near_move != r.move:
        text += f" ({_cm_of(r.near_move)} toward the {task.reach}'s centre within {_cm_of(near_of(task))})"
    if task.goal_measure:
        text += f" ({r.angle:.3f} of {task.goal_measure})"
    return text


_NUM = r"(-?\d+(?:\.\d+)?)"
_PAIR = rf"{_NUM} cm -> {_NUM} cm \({_NUM} cm (closer|farther)\)"
"""``before -> after (change closer|farther)``: four groups."""


def _find(pattern: str, text: str) -> re.Match[str] | None:
    return re.search(r"^- " + pattern + r"\s*$", text, re.MULTILINE)


def _metres(m: re.Match[str] | None) -> float | None:
    """A line's centimetres (its first group) in metres; ``None`` where the line is absent."""
    return float(m.group(1)) / 100 if m else None


def parse_facts(task: TaskSpec, text: str) -> Facts:
    """The :class:`Facts` a scene text's rule check states (the inverse of :func:`format_facts`).

    Raises ``ValueError`` naming the line it could not find (a scene text without a rule check,
    e.g. from a plugin's own ``describe_scene``).
    """
    if HEADER not in text:
        raise ValueError(f"the scene text has no rule check (a line {HEADER!r}); it cannot be judged by the rules")
    text = text[text.index(HEADER) :]
    r = re.escape(task.reach)

    def need(pattern: str, what: str) -> re.Match[str]:
        m = _find(pattern, text)
        if m is None:
            raise ValueError(f"the scene text's rule check has no {what} line")
        return m

    def pair(m: re.Match[str], first: int = 1) -> tuple[float, float]:
        """(before, after) in metres, the change as stated (the rules compare the change)."""
        before, change = float(m.group(first)), float(m.group(first + 2))  # cm
        return before / 100, (before - (change if m.group(first + 3) == "closer" else -change)) / 100

    yes = {"yes": True, "no": False}
    phase = need(r"phase at the reference state: (\S+)", "phase").group(1)
    solved = yes[need(r"task solved in this motion: (yes|no)", "solved").group(1)]
    reach = need(rf"gripper -> {r}: {_PAIR}; within [\d.]+ cm of {r}: (yes|no) -> (yes|no)", "reach")
    measure = None
    if task.goal_measure is not None:
        m = need(rf"{re.escape(task.goal_measure)}: {_NUM} -> {_NUM} \((grew|shrank) by {_NUM}\)", task.goal_measure)
        grew = float(m.group(4)) if m.group(3) == "grew" else -float(m.group(4))
        measure = (float(m.group(1)), float(m.group(1)) + grew)
    way_m = _find(rf"gripper's way in to {r} \(from above, fingers open\): {_PAIR}", text)
    tipped = _find(rf"{r} knocked over: yes", text) is not None
    grasped = (False, False)
    if task.grasp:
        g = need(rf"{r} grasped: (yes|no) -> (yes|no)", "grasp")
        grasped = (yes[g.group(1)], yes[g.group(2)])
    at_goal = None
    if task.release and task.carry:
        at_goal = yes[need(rf"{re.escape(task.carry)} over the .* at the reference state: (yes|no)", "goal").group(1)]
    carry_m = None
    if task.carry and task.goal:
        carry_m = _find(rf"{re.escape(task.carry)} -> {re.escape(task.goal)}: {_PAIR}", text)
    cmd = need(r"gripper command: (open|close) -> (open|close)", "gripper command")
    return Facts(
        phase=phase,
        solved=solved,
        reach=pair(reach),
        at_reach=(yes[reach.group(5)], yes[reach.group(6)]),
        grasped=grasped,
        closed=(cmd.group(1) == "close", cmd.group(2) == "close"),
        way=pair(way_m) if way_m else None,
        measure=measure,
        carry=pair(carry_m) if carry_m else None,
        at_goal=at_goal,
        closed_off_axis=_metres(_find(rf"fingers closed {_NUM} cm off {r}'s vertical axis", text)),
        tipped=tipped,
        grasped_off_axis=_metres(_find(rf"grasped {_NUM} cm off {r}'s vertical axis", text)),
    )


def _cm_of(metres: float) -> str:
    return f"{metres * 100:.1f} cm"


def rules_prompt(task: TaskSpec) -> str:
    """The evaluator prompt's rules: the order :func:`~lafite_core.feedback.rules.decide` applies them,
    with the task's thresholds (the ``{rules}`` placeholder)."""
    r, near = task.rules, near_of(task)
    move, reach = _cm_of(r.move), task.reach
    centre = _cm_of(r.near_move if r.near_move is not None else r.move)
    rules = ["The task was solved in this motion: good move."]
    if task.goal_measure:
        rule = (
            f"{task.goal_measure} grew by more than {r.angle:.3f}: good move; it shrank by more than "
            f"{r.angle:.3f}: bad move."
        )
        if not task.grasp:
            rule += f" Within {_cm_of(near)} of the {reach} before and after, with no such change: cannot tell."
        rules.append(rule)
    if task.grasp:
        lost = f"The {reach} was grasped at the reference state and is not now: bad move"
        if task.release:
            lost += (
                f", unless the {task.carry} was over the {task.goal} at the reference state: "
                "then it was released there, a good move"
            )
        rules.append(lost + ".")
        grasped = f"The {reach} became grasped in this motion: good move"
        if r.grasp_xy is not None:
            grasped += f", unless it was grasped more than {_cm_of(r.grasp_xy)} off its vertical axis: cannot tell"
        rules.append(grasped + ".")
    if task.carry and task.goal:
        rules.append(
            f"The {reach} was grasped at the reference state: {task.carry} -> {task.goal} shrank by more than "
            f"{move}: good move; it grew by more than {move}: bad move; otherwise cannot tell."
        )
    if r.close_xy is not None:
        rules.append(f"The fingers closed more than {_cm_of(r.close_xy)} off the {reach}'s vertical axis: bad move.")
    rules.append(f"The rule check says the {reach} was knocked over: bad move.")
    at = [f"no longer within {_cm_of(near)} and gripper -> {reach} grew by more than {move}: bad move;"]
    if task.grasp:
        at.append("the gripper command went from open to close: good move; from close to open: bad move;")
    at.append(
        f"otherwise gripper -> {reach} shrank by more than {centre}: good move; grew by more than {centre}: "
        "bad move; otherwise cannot tell."
    )
    rules.append(f"Within {_cm_of(near)} of the {reach} at the reference state: " + " ".join(at))
    rules.append(
        f"Otherwise (approach): the gripper's way to the {reach} (the way in from above where the rule check "
        f"gives one, else gripper -> {reach}) shrank by more than {move}: good move; grew by more than {move}: "
        "bad move; otherwise cannot tell."
    )
    return "\n".join(f"{n}. {rule}" for n, rule in enumerate(rules, 1))
