"""The reference state: what a query's motion is judged against.

Every query shows the teacher a motion from a *reference state* to the scene now. Which state that
is belongs to the feedback loop, not to a teacher, so that the oracle, an LLM's scene text and a
person's screen all judge the same motion. A :class:`ReferenceRule` says when the reference moves
to the queried state:

* ``since_last_verdict`` (default, :class:`SinceLastVerdict`): only after a +1 or a -1. A slow
  drift back is judged against the same anchor as the fast move that earned the +1, so the
  feedback over an episode sums to roughly net progress / threshold, like potential-based shaping.
  Judging against the previous query instead can be farmed (fast in, slow out), and PPO finds
  the farm instead of the task (docs/results.md, "Query schedules and teacher noise").
* ``since_last_query`` (:class:`SinceLastQuery`): after every query, the paper's s_t -> s_t+k.

Example:
    >>> rule = reference_rule("since_last_verdict")
    >>> rule.moves(1), rule.moves(0), reference_rule("since_last_query").moves(0)
    (True, False, True)
"""

from __future__ import annotations

from abc import ABC, abstractmethod


class ReferenceRule(ABC):
    """When the reference state of an env moves to the state it was just queried at."""

    name: str

    @abstractmethod
    def moves(self, score: int) -> bool:
        """Whether a verdict of ``score`` (+1, -1 or 0) moves the reference to the queried state."""


class SinceLastVerdict(ReferenceRule):
    """The anchor moves only on a decisive verdict (+1 or -1)."""

    name = "since_last_verdict"

    def moves(self, score: int) -> bool:
        return score != 0


class SinceLastQuery(ReferenceRule):
    """The reference moves after every answered query (the paper's s_t -> s_t+k)."""

    name = "since_last_query"

    def moves(self, score: int) -> bool:
        return True


REFERENCE_RULES: dict[str, type[ReferenceRule]] = {r.name: r for r in (SinceLastVerdict, SinceLastQuery)}
REFERENCES = tuple(REFERENCE_RULES)
"""Valid ``feedback.reference`` values."""


def reference_rule(name: str) -> ReferenceRule:
    """The rule called ``name``; an unknown name raises ``ValueError`` listing the valid ones."""
    if name not in REFERENCE_RULES:
        raise ValueError(f"feedback.reference must be one of {list(REFERENCES)}; received {name!r}")
    return REFERENCE_RULES[name]()
