"""``text_rules``: the teaching rules applied to the scene text alone, as a literal reader of the prompt.

It reads only :attr:`Query.scene_text <lafite_core.values.Query.scene_text>` (never the
``SceneState`` behind it) and the task's rules, the ones the evaluator prompt states: its verdicts
are what an LLM that follows the prompt exactly can at best give, and agreeing with the rule
oracle shows that the text carries what a judge needs. The same judge answers over HTTP as an
OpenAI-compatible server (:mod:`lafite_rule_oracle.text_server`), so the whole LLM path can be
trained and benchmarked with a competent judge.

Example:
    >>> from lafite_core.envs.tasks import BUILTIN_TASKS
    >>> from lafite_core.feedback.describe import describe_transition
    >>> from lafite_core.values import SceneState, Transition
    >>> lift = BUILTIN_TASKS["lift"]
    >>> a = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    >>> b = SceneState(objects={"gripper": (0, 0, 0.99), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)}, step=4)
    >>> judge_text(lift, describe_transition(lift, Transition(a, b)))
    (0, 'approach: gripper 1.0 cm no progress toward cube')
"""

from __future__ import annotations

from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.rule_text import parse_facts
from lafite_core.feedback.rules import decide
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.values import Query, Verdict

ANSWER = {1: "good move", -1: "bad move", 0: "cannot tell"}
"""What the judge answers for each score (the evaluator prompt's three answers)."""


def judge_text(task: TaskSpec, scene_text: str) -> tuple[int, str]:
    """Judge a scene text by ``task``'s rules: (score, reason). A text without a rule check raises ``ValueError``."""
    score, reason, _ = decide(task, parse_facts(task, scene_text))
    return score, reason


def answer(task: TaskSpec, scene_text: str) -> str:
    """The judge's reply, as an LLM would write it: ``"good move (approach: ...)"``, ``"cannot tell (...)"``."""
    try:
        score, reason = judge_text(task, scene_text)
    except ValueError as exc:
        return f"cannot tell ({exc})"
    return f"{ANSWER[score]} ({reason})"


class TextRulesJudge(FeedbackSource):
    """The rules on each query's scene text only (no options; the thresholds are ``feedback.rules``)."""

    name = "text_rules"

    def __init__(self, task: TaskSpec) -> None:
        self.task = task

    @staticmethod
    def from_options(task: TaskSpec, options: dict[str, Any] | None = None, ctx: Any = None) -> TextRulesJudge:
        if options:
            raise ValueError(
                f"feedback.options: text_rules takes no options, received {sorted(options)}; "
                "its thresholds are feedback.rules"
            )
        return TextRulesJudge(task)

    def judge(self, queries: list[Query]) -> list[Verdict]:
        out = []
        for q in queries:
            try:
                score, reason = judge_text(self.task, q.scene_text)
            except ValueError as exc:  # a scene text without a rule check: counted, never fatal
                out.append(Verdict(0, text="", source=self.name, error=str(exc)))
                continue
            out.append(Verdict(score, text=f"{ANSWER[score]} ({reason})", source=self.name))
        return out
