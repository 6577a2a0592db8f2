"""What a question carries besides its prompts: the tools the model may call and the form of its answer.

Tools come in two protocols (``feedback.options.tools``):

- ``native``: OpenAI tool calls. The request lists the tools (:meth:`ToolProtocol.schemas`); the
  reply's ``tool_calls`` are run on the transition's final scene and answered with ``tool`` messages.
- ``text``: for servers without tool calls. The system prompt explains the protocol
  (:meth:`ToolProtocol.instructions`); a reply such as ``distance(gripper, cube)`` that is not yet a
  verdict is answered with ``distance(gripper, cube) = 0.1200`` and the question again.

Unknown tools, unknown objects and bad arguments get an error text back, never an exception.
``constrain`` forces the final answer to one of :data:`ANSWERS` (llama.cpp's grammar, vLLM's
structured outputs).

Example:
    >>> from lafite_core.feedback.tools import DISTANCE
    >>> from lafite_core.values import SceneState
    >>> scene = SceneState(objects={"gripper": (0.0, 0.0, 0.95), "cube": (0.0, 0.0, 0.83)})
    >>> text = ToolProtocol("text", {"distance": DISTANCE})
    >>> info = {"tool_calls": 0}
    >>> text.follow_up({"content": "distance(gripper, cube)"}, scene, info, lambda t: Verdict(0))[1]["content"]
    'distance(gripper, cube) = 0.1200\\nNow answer: good move or bad move?'
    >>> text.follow_up({"content": "good move"}, scene, info, lambda t: Verdict(1)) is None, info
    (True, {'tool_calls': 1})
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from typing import Any

from lafite_core.feedback.tools import ToolSpec
from lafite_core.llm.client import TeacherError, content_text
from lafite_core.values import SceneState, Verdict

ANSWERS = ("good move", "bad move")
GRAMMAR = 'root ::= "good move" | "bad move"'
TEXT_CALL = re.compile(r"\b([A-Za-z_]\w*)\(\s*([^()]*?)\s*\)")
"""A call in the text protocol: ``name(arg, arg)``."""


def constrain_body(mode: str) -> dict[str, Any]:
    """The request fields that force the final answer to "good move" or "bad move" (``constrain``).

    Example:
        >>> constrain_body("structured_outputs"), constrain_body("none")
        ({'structured_outputs': {'choice': ['good move', 'bad move']}}, {})
    """
    if mode == "grammar":
        return {"grammar": GRAMMAR}
    if mode == "structured_outputs":
        return {"structured_outputs": {"choice": list(ANSWERS)}}
    return {}


class ToolProtocol:
    """The tools a teacher's model may call (none when ``mode`` is ``none``) and how it calls them.

    Args:
        mode: ``native``, ``text`` or ``none`` (``feedback.options.tools``).
        tools: the tools by name (``register_tools`` hook).
    """

    def __init__(self, mode: str, tools: dict[str, ToolSpec]) -> None:
        self.mode = mode
        self.tools = tools if mode != "none" else {}

    def instructions(self, reach: str) -> str:
        """What the system prompt says about the tools (``{tools}`` in a prompt file)."""
        if self.mode == "text" and self.tools:
            calls = "; ".join(
                f"{t.name}({', '.join(t.parameters.get('properties', {}))}): {t.description.rstrip().rstrip('.')}"
                for t in self.tools.values()  # one full stop after the list, not ".." after a description
            )
            return (
                f"Tools: {calls}. To use one, reply with only the call, e.g. distance(gripper, {reach}); "
                "you will get its result. Then answer."
            )
        if self.mode == "native" and self.tools:
            return "You may call the provided tools to measure the scene before you answer."
        return ""

    def schemas(self) -> list[dict[str, Any]]:
        """The tools as the request's ``tools`` field (native tool calls)."""
        return [
            {"type": "function", "function": {"name": t.name, "description": t.description, "parameters": t.parameters}}
            for t in self.tools.values()
        ]

    def follow_up(
        self,
        message: dict[str, Any],
        scene: SceneState,
        info: dict[str, Any],
        parse: Callable[[str], Verdict],
    ) -> list[dict[str, Any]] | None:
        """The messages that answer the tool calls in the reply ``message`` (the reply itself first);
        ``None`` when it calls no tool, so its text is the answer. Counts ``info["tool_calls"]``."""
        calls = message.get("tool_calls") or []
        text = content_text(message)
        if not isinstance(calls, list) or not all(isinstance(c, dict) for c in calls):
            raise TeacherError(f"tool_calls must be a list of objects; received {calls!r:.120}")
        if calls:
            out = [{"role": "assistant", "content": text, "tool_calls": calls}]
            out += [self.run_native_call(call, scene, info) for call in calls]
            return out
        if self.mode == "text":
            m = TEXT_CALL.search(text)
            if m and m.group(1) in self.tools and parse(text).score == 0:
                result = self.run_text_call(m.group(1), m.group(2), scene, info)
                return [
                    {"role": "assistant", "content": text},
                    {"role": "user", "content": f"{m.group(0)} = {result}\nNow answer: good move or bad move?"},
                ]
        return None

    def run_native_call(self, call: dict[str, Any], scene: SceneState, info: dict[str, Any]) -> dict[str, Any]:
        """One native tool call, answered as a ``tool`` message."""
        info["tool_calls"] += 1
        fn = call.get("function")
        fn = fn if isinstance(fn, dict) else {}
        name = fn.get("name", "")
        raw = fn.get("arguments") or "{}"
        try:  # a JSON text, as the API sends it; some servers send the object itself
            args = json.loads(raw) if isinstance(raw, str) else raw
            if not isinstance(args, dict):
                raise ValueError
        except ValueError:
            result = f"error: arguments must be a JSON object; received {raw!r}"
        else:
            result = self.call(name, args, scene)
        return {"role": "tool", "tool_call_id": call.get("id", ""), "content": result}

    def run_text_call(self, name: str, raw_args: str, scene: SceneState, info: dict[str, Any]) -> str:
        """One call of the text protocol (``raw_args``: what stood between the parentheses)."""
        info["tool_calls"] += 1
        values = [a.strip().strip("'\"") for a in raw_args.split(",") if a.strip()]
        params = list(self.tools[name].parameters.get("properties", {}))
        if len(values) != len(params):
            return f"error: {name} takes {len(params)} arguments ({', '.join(params)}); received {len(values)}"
        return self.call(name, dict(zip(params, values)), scene)

    def call(self, name: str, args: dict[str, Any], scene: SceneState) -> str:
        """The tool ``name`` on ``scene``; an error text for an unknown tool."""
        tool = self.tools.get(name)
        if tool is None:
            return f"error: unknown tool {name!r}; available tools are {sorted(self.tools)}"
        return tool.call(scene, args)
