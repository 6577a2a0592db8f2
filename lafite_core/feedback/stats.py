"""What the feedback loop counts: answers by verdict, failures, latency and what answers cost.

:class:`FeedbackStats` is what :meth:`FeedbackLoop.pop_stats <lafite_core.feedback.loop.FeedbackLoop.pop_stats>`
returns for one ``metrics.csv`` row; its :class:`TeacherUsage` is the typed schema of the accounting
numbers a teacher may put in :attr:`Verdict.info <lafite_core.values.Verdict.info>`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from lafite_core.values import Verdict


@dataclass
class TeacherUsage:
    """Accounting summed over answers, read from each verdict's ``info`` by these names.

    A teacher reports what an answer cost under these keys (the LLM teachers do); other numbers
    in ``info`` stay in ``feedback.jsonl`` and are not summed.

    Example:
        >>> u = TeacherUsage()
        >>> u.add({"prompt_tokens": 120, "completion_tokens": 3, "server": "http://x", "reaction_s": 0.8})
        >>> u.add({"prompt_tokens": 80, "cost_usd": 0.001})
        >>> u.prompt_tokens, u.completion_tokens, u.cost_usd
        (200, 3, 0.001)
    """

    prompt_tokens: int = 0
    completion_tokens: int = 0
    tool_calls: int = 0
    cache_hits: int = 0
    llm_errors: int = 0
    """Requests that failed after retries (the verdict then carries ``error``)."""
    cost_usd: float = 0.0

    def add(self, info: dict[str, Any]) -> None:
        """Add one verdict's ``info`` (keys not declared here are ignored)."""
        for f in fields(self):
            value = info.get(f.name)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                setattr(self, f.name, getattr(self, f.name) + type(getattr(self, f.name))(value))


@dataclass
class FeedbackStats:
    """Counters since the last :meth:`FeedbackLoop.pop_stats <lafite_core.feedback.loop.FeedbackLoop.pop_stats>`."""

    queries: int = 0
    good: int = 0
    bad: int = 0
    neutral: int = 0
    errors: int = 0
    latency_sum: float = 0.0
    usage: TeacherUsage = field(default_factory=TeacherUsage)
    servers: dict[str, list[int]] = field(default_factory=dict)
    """Per server (a verdict's ``info["server"]``): ``[answered, failed]`` queries."""

    def count(self, v: Verdict, latency: float) -> None:
        """Count one answered query; ``latency`` stands in where the verdict has none of its own."""
        self.queries += 1
        self.good += v.score == 1
        self.bad += v.score == -1
        self.neutral += v.score == 0
        self.errors += v.error is not None
        self.latency_sum += v.latency_s or latency
        server = v.info.get("server")
        if isinstance(server, str):
            self.servers.setdefault(server, [0, 0])[0 if v.error is None else 1] += 1
        self.usage.add(v.info)
