"""What the browser teacher shares with ``keyboard_human``: keys, option checks, verdicts, tally.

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
    "check_keys",
    "check_limits",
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


def check_keys(keys: dict[str, str] | None) -> dict[str, str]:
    """The full key map (defaults: ``keyboard_human``'s), or a one-line ``ValueError``.

    Example:
        >>> check_keys({"good": "1"})["good"], check_keys(None)["skip"]
        ('1', ' ')
        >>> check_keys({"good": "b"})
        Traceback (most recent call last):
        ...
        ValueError: feedback.options.keys: two actions share a key: {'good': 'b', 'bad': 'b', ...}
    """
    if keys is not None and not isinstance(keys, dict):
        raise ValueError(f"feedback.options.keys: expected a mapping of action to key, received {keys!r}")
    merged = {**DEFAULT_KEYS, **(keys or {})}
    for action, key in merged.items():
        if action not in DEFAULT_KEYS:
            raise ValueError(f"feedback.options.keys: unknown action {action!r}; valid are {sorted(DEFAULT_KEYS)}")
        if not isinstance(key, str) or len(key) != 1:
            raise ValueError(f"feedback.options.keys.{action}: expected one character, received {key!r}")
    if len(set(merged.values())) != len(merged):
        raise ValueError(f"feedback.options.keys: two actions share a key: {merged}")
    return merged


def check_limits(timeout_s: float, max_per_step: int, envs: list[int] | None) -> None:
    """``timeout_s >= 0``, ``max_per_step >= 1``, ``envs`` a list of env indices, as ``keyboard_human``."""
    if timeout_s < 0:
        raise ValueError(f"feedback.options.timeout_s: must be >= 0, received {timeout_s!r}")
    if max_per_step < 1:
        raise ValueError(f"feedback.options.max_per_step: must be >= 1, received {max_per_step!r}")
    for e in envs or []:
        if not isinstance(e, int) or isinstance(e, bool) or e < 0:
            raise ValueError(f"feedback.options.envs: expected env indices (integers >= 0), received {envs!r}")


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
