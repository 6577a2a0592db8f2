"""What an LLM teacher says to the model: the static system prompt, then one question per query.

The system prompt is the same in every request, so servers with prefix caching reuse it: the
task's *scene observer* prompt, its *motion evaluator* prompt (``lafite_core/prompts/`` filled in
from the :class:`~lafite_core.envs.tasks.TaskSpec`, or the user's ``feedback.prompts`` files), then
any worked examples. The question is the scene text and, for vision-language models, camera
frames as base64 PNG ``image_url`` parts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.advice import ADVICE_PROMPT
from lafite_core.feedback.describe import describe_transition
from lafite_core.llm.examples import draw_examples, format_examples, load_examples
from lafite_core.llm.options import LLMOptions
from lafite_core.llm.protocol import TEXT_CALL
from lafite_core.values import Query

ASK = "Was the motion since the reference state a good move, a bad move, or can you not tell?"


def system_prompt(
    task: TaskSpec,
    tools_text: str,
    tools: dict[str, Any],
    prompt_files: dict[str, str],
    examples: list[dict[str, str]],
    advice: bool = False,
) -> str:
    """The static text of every request: observer prompt, evaluator prompt, worked examples.

    Args:
        task: fills the prompts' placeholders.
        tools_text: what the prompts say about the tools (``{tools}``).
        tools: the tools, by name (a prompt file's calls must name the task's objects).
        prompt_files: ``feedback.prompts``: your own ``observer`` / ``evaluator`` files.
        examples: worked examples (:func:`worked_examples`).
        advice: ask for corrective advice after the verdict (:data:`~lafite_core.feedback.advice.ADVICE_PROMPT`).
    """
    parts = []
    for kind in ("observer", "evaluator"):
        path = prompt_files.get(kind)
        if path:
            p = Path(path).expanduser()
            if not p.is_file():
                raise ValueError(f"feedback.prompts.{kind}: file {str(p)!r} not found")
            text = p.read_text(encoding="utf-8")
            check_prompt(f"feedback.prompts.{kind}", p, text, task, tools)
            parts.append(task.fill_prompt(text, tools_text))
        else:
            parts.append(task.prompt(kind, tools_text))
    if advice:
        parts[-1] += "\n" + ADVICE_PROMPT
    if examples:
        parts.append(format_examples(examples))
    return "\n\n".join(parts)


def question_messages(system: str, query: Query, images: str = "none", max_images: int = 8) -> list[dict[str, Any]]:
    """The chat of one question: the system prompt, then the scene text (and frames, per ``images``)."""
    frames = pick_frames(query.transition.frames, images, max_images)
    if not frames:
        return [
            {"role": "system", "content": system},
            {"role": "user", "content": f"{query.scene_text}\n{ASK}"},
        ]
    shown = "the camera image now"
    if len(frames) > 1:
        shown = f"{len(frames)} camera images of the motion, oldest first (the first at the reference state)"
    text = {"type": "text", "text": f"{query.scene_text}\nBelow: {shown}.\n{ASK}"}
    return [
        {"role": "system", "content": system},
        {"role": "user", "content": [text, *(image_part(f) for f in frames)]},
    ]


def pick_frames(frames: tuple[Any, ...] | list[Any], mode: str, most: int = 8) -> list[Any]:
    """The frames a question shows: none, the first and the last, or at most ``most`` evenly spaced.

    Example:
        >>> pick_frames(list(range(10)), "first_last"), pick_frames(list(range(10)), "all", 4)
        ([0, 9], [0, 3, 6, 9])
    """
    if mode == "none" or not frames:
        return []
    if len(frames) == 1:
        return [frames[0]]
    if mode == "first_last":
        return [frames[0], frames[-1]]
    n = min(len(frames), max(2, most))
    return [frames[round(k * (len(frames) - 1) / (n - 1))] for k in range(n)]


def image_part(frame: Any) -> dict[str, Any]:
    """One frame as a Chat Completions image part (``image_url`` with a base64 PNG data URL)."""
    import base64
    import io

    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="PNG")
    return {
        "type": "image_url",
        "image_url": {"url": "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()},
    }


def with_test_frames(probe: Query) -> Query:
    """``probe`` with two made-up 64 x 64 frames (the start-up check asks with images too)."""
    from dataclasses import replace

    import numpy as np

    ramp = np.linspace(0, 255, 64, dtype=np.uint8)
    a = np.stack([np.tile(ramp, (64, 1)), np.tile(ramp[:, None], (1, 64)), np.full((64, 64), 96, np.uint8)], -1)
    return replace(probe, transition=replace(probe.transition, frames=(a, a[::-1].copy())))


def check_prompt(where: str, path: Path, text: str, task: TaskSpec, tools: dict[str, Any]) -> None:
    """A user's prompt file: placeholders must be known and tool calls must name the task's objects.

    Example:
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> from lafite_core.feedback.tools import DISTANCE
        >>> lift = BUILTIN_TASKS["lift"]
        >>> check_prompt("p", Path("p.txt"), "e.g. distance(gripper, cub)", lift, {"distance": DISTANCE})
        Traceback (most recent call last):
        ...
        ValueError: p: p.txt line 1: distance(gripper, cub) names 'cub', not an object of task lift; ...
    """
    names = ["gripper", *task.objects]
    for n, line in enumerate(text.splitlines(), 1):
        for m in TEXT_CALL.finditer(line):
            if m.group(1) not in tools:
                continue
            for arg in (a.strip().strip("'\"") for a in m.group(2).split(",") if a.strip()):
                if arg not in names and not arg.startswith("{"):
                    raise ValueError(
                        f"{where}: {path} line {n}: {m.group(0)} names {arg!r}, not an object of task {task.name}; "
                        f"valid objects are {names}"
                    )
    problem = task.placeholder_error(text)
    if problem:
        raise ValueError(f"{where}: {path}: {problem}")


def worked_examples(task: TaskSpec, opts: LLMOptions, ctx: Any) -> list[dict[str, str]]:
    """The examples ``opts`` asks for: from ``examples_file``, else ``examples`` drawn by the rule oracle."""
    if opts.examples_file:
        return load_examples(opts.examples_file)[: opts.examples or None]
    if not opts.examples:
        return []
    factory = (getattr(ctx, "sources", None) or {}).get("rule_oracle")
    if factory is None:
        raise ValueError(
            "feedback.options.examples: drawing examples needs the rule_oracle source, which is not registered "
            "(see lafite plugins); or give your own with examples_file"
        )
    describe = getattr(ctx, "describe", None) or describe_transition
    return draw_examples(task, opts.examples, factory(task, {}, ctx).judge, describe, getattr(ctx, "seed", 0))
