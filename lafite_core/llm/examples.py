"""Worked examples for LLM teachers: short solved transitions in the static part of the prompt.

``feedback.options.examples: k`` draws ``k`` examples once per run: scripted transitions of each
phase of the task (approach, grasp, carry or open; a good and a bad one each), described exactly
as queries are, and judged by the rule oracle, whose reason becomes the example's one-line
explanation. Every request of the run shares them, so a server's prefix cache keeps them cheap.
``examples_file`` supplies your own instead: a YAML list of ``{scene: text, answer: good move |
bad move, reason: text}``.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from lafite_core.envs.tasks import TaskSpec
from lafite_core.values import Query, SceneState, Transition, Vec3

Example = dict[str, str]


def _add(p: Vec3, d: tuple[float, ...], scale: float = 1.0) -> Vec3:
    return (p[0] + d[0] * scale, p[1] + d[1] * scale, p[2] + d[2] * scale)


def _unit(rng: random.Random) -> tuple[float, ...]:
    x, y, z = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.3, 1)
    n = (x * x + y * y + z * z) ** 0.5
    return (x / n, y / n, z / n)


def scripted_transitions(task: TaskSpec, rng: random.Random) -> list[Transition]:
    """One good and one bad scripted transition of every phase ``task`` has (before the oracle's say)."""
    reach: Vec3 = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.83)
    objects: dict[str, Vec3] = {}
    for name in task.objects:
        objects[name] = _add(reach, (rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0))
    objects[task.reach] = reach
    if task.goal and task.carry:
        objects[task.goal] = _add(objects[task.carry], (rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.1))
    measures = {task.goal_measure: 0.1} if task.goal_measure else {}

    def scene(gripper: Vec3, step: int, **kw: Any) -> SceneState:
        objs = {"gripper": gripper, **objects, **kw.pop("moved", {})}
        return SceneState(
            objects=objs,
            gripper_opening=kw.pop("opening", 0.078),
            measures=kw.pop("measures", measures),
            step=step,
            **kw,
        )

    out = []
    step = rng.randrange(2, 20) * 4
    far = _add(reach, _unit(rng), rng.uniform(0.08, 0.2))
    toward = tuple(reach[i] - far[i] for i in range(3))
    d = rng.uniform(0.03, 0.06) / max(1e-9, sum(c * c for c in toward) ** 0.5)
    for sign in (1, -1):  # approach: toward the object, or away from it
        out.append(Transition(scene(far, step), scene(_add(far, toward, sign * d), step + 4)))
    at = _add(reach, (0.0, 0.0, rng.uniform(0.0, 0.01)))
    if task.grasp:  # grasp: close the gripper at the object, or open it again
        out.append(Transition(scene(at, step), scene(at, step + 4, gripper_closed=True, opening=0.05)))
        out.append(Transition(scene(at, step, gripper_closed=True, opening=0.05), scene(at, step + 4, opening=0.078)))
    if task.carry and task.goal:  # carry: holding it, toward the goal or away from it
        goal = objects[task.goal]
        dirn = tuple(goal[i] - reach[i] for i in range(3))
        d = rng.uniform(0.03, 0.05) / max(1e-9, sum(c * c for c in dirn) ** 0.5)
        held = {"gripper_closed": True, "grasped": True, "opening": 0.05}
        for sign in (1, -1):
            moved = _add(reach, dirn, sign * d)
            before = scene(at, step, **held)
            after = scene(_add(at, dirn, sign * d), step + 4, moved={task.carry: moved}, **held)
            out.append(Transition(before, after))
    if task.goal_measure:  # a measure to increase, e.g. a door angle
        for sign in (1, -1):
            grown = {task.goal_measure: 0.1 + sign * rng.uniform(0.04, 0.08)}
            before = scene(at, step, gripper_closed=True, opening=0.03)
            out.append(Transition(before, scene(at, step + 4, gripper_closed=True, opening=0.03, measures=grown)))
    return out


def draw_examples(
    task: TaskSpec,
    k: int,
    judge: Callable[[list[Query]], list[Any]],
    describe: Callable[[TaskSpec, Transition], str],
    seed: int = 0,
) -> list[Example]:
    """``k`` solved examples: scripted transitions judged by ``judge`` (the rule oracle), in the order
    approach good, approach bad, grasp good, grasp bad, carry good, ... (then a new random scene),
    decisive verdicts only; the same ``seed`` gives the same examples."""
    rng = random.Random(seed)
    out: list[Example] = []
    while len(out) < k:
        trs = scripted_transitions(task, rng)
        queries = [Query(0, 0, task.name, tr, describe(task, tr), task.phase(tr.before)) for tr in trs]
        decisive = [
            {"scene": q.scene_text, "answer": "good move" if v.score > 0 else "bad move", "reason": _reason(v.text)}
            for q, v in zip(queries, judge(queries))
            if v.score != 0
        ]
        if not decisive:
            raise ValueError(f"feedback.options.examples: the oracle judged no scripted {task.name} transition")
        out += decisive
    return out[:k]


def _reason(text: str) -> str:
    return text[text.find("(") + 1 : text.rfind(")")] if "(" in text and text.endswith(")") else text


def load_examples(path: str | Path, where: str = "feedback.options.examples_file") -> list[Example]:
    """Read a YAML list of ``{scene, answer, reason}``; one-line errors name the item and the key."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"{where}: file {str(p)!r} not found")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: {str(p)!r} is not valid YAML ({type(exc).__name__})") from None
    if not isinstance(data, list) or not data:
        raise ValueError(
            f"{where}: expected a non-empty list of {{scene, answer, reason}}, received {type(data).__name__}"
        )
    out = []
    for i, item in enumerate(data):
        if not isinstance(item, dict) or not isinstance(item.get("scene"), str):
            raise ValueError(f"{where}: item {i} needs a 'scene' text; received {item!r:.80}")
        if item.get("answer") not in ("good move", "bad move"):
            raise ValueError(
                f"{where}: item {i}: answer must be 'good move' or 'bad move', received {item.get('answer')!r}"
            )
        out.append({"scene": item["scene"].strip(), "answer": item["answer"], "reason": str(item.get("reason", ""))})
    return out


def format_examples(examples: list[Example]) -> str:
    """The prompt block: each example's scene text, then its answer and one-line reason."""
    parts = ["Solved examples (the same kind of motion text, then the right answer):"]
    for i, ex in enumerate(examples, 1):
        reason = f" ({ex['reason']})" if ex["reason"] else ""
        parts.append(f"Example {i}:\n{ex['scene']}\nAnswer: {ex['answer']}{reason}")
    return "\n\n".join(parts)
