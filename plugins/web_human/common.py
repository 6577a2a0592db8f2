"""What the browser teacher shares with ``keyboard_human``: keys, verdicts, tally (the options
are ``keyboard_human``'s :class:`~lafite_keyboard_human.teacher.HumanOptions` plus ``port`` and ``fps``).

Both teachers ask a person the same question (the scene text, the step, the tally) and record
the answer the same way, so that a session's ``feedback.jsonl`` reads the same whichever of the
two was used and ``feedback.source: replay`` replays either.
"""

from __future__ import annotations

from lafite_core.values import Query, Verdict
from lafite_keyboard_human.teacher import DEFAULT_KEYS, _show

__all__ = [
    "ANSWERS",
    "DEFAULT_KEYS",
    "SCORES",
    "TEXTS",
    "answer_verdict",
    "asked_indices",
    "show_key",
    "timeout_verdict",
]

ANSWERS = ("good", "bad", "skip")
"""The actions that answer a question (``pause`` and ``quit`` do not)."""
SCORES = {"good": 1, "bad": -1, "skip": 0}
TEXTS = {"good": "good move", "bad": "bad move", "skip": "skip"}


def show_key(key: str) -> str:
    """How a key is named to a person (``"space"`` for ``" "``).

    Example:
        >>> show_key(" "), show_key("g")
        ('space', 'g')
    """
    return _show(key)


def asked_indices(queries: list[Query], envs: set[int], max_per_step: int) -> list[int]:
    """Which of one step's queries a person is asked: those about ``envs``, at most ``max_per_step``."""
    return [i for i, q in enumerate(queries) if q.env_index in envs][:max_per_step]


def answer_verdict(source: str, action: str, reaction_s: float, key: str, **info: object) -> Verdict:
    """The verdict for a person's answer, recorded exactly as ``keyboard_human`` records it.

    Example:
        >>> v = answer_verdict("web_human", "bad", 1.23456, "b", via="click")
        >>> v.score, v.text, v.info
        (-1, 'bad move', {'reaction_s': 1.235, 'key': 'b', 'via': 'click'})
    """
    return Verdict(
        SCORES[action],
        text=TEXTS[action],
        source=source,
        latency_s=reaction_s,
        info={"reaction_s": round(reaction_s, 3), "key": key, **info},
    )


def timeout_verdict(source: str, timeout_s: float) -> Verdict:
    """No answer within ``timeout_s``: neutral, flagged ``info.timeout`` (summed into metrics)."""
    return Verdict(0, text="", source=source, latency_s=timeout_s, info={"timeout": 1})
