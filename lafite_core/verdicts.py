"""The default verdict parser: "good move" / "bad move" text to +1 / -1 / 0."""

from __future__ import annotations

import re

from lafite_core.values import Verdict

_NEGATIONS = r"(?:not|n't|never|no|hardly|isn't|wasn't|is not|was not)"
_PHRASE = re.compile(
    rf"(?P<neg>\b{_NEGATIONS}\s+(?:a\s+|an\s+|really\s+|very\s+)*)?\b(?P<word>good|bad)\s+(?:move|motion|action|step)\b",
    re.IGNORECASE,
)
_ANSWER_PREFIX = re.compile(r"(?:answer|verdict|final answer)\s*[:=\-]\s*", re.IGNORECASE)


def parse_verdict(text: str) -> Verdict:
    """Parse a teacher's reply into a :class:`Verdict`.

    Recognises "good move" / "bad move" (also "motion", "action", "step"), any case and
    punctuation; a negation flips it ("not a good move" is bad). When both appear, an explicit
    ``Answer: ...`` wins, otherwise the last statement does; anything else is neutral.

    Example:
        >>> parse_verdict("Good move!").score
        1
        >>> parse_verdict("This is not a good move.").score
        -1
        >>> parse_verdict("I cannot tell").score
        0
    """
    if not isinstance(text, str):
        return Verdict(0, text=repr(text), error=f"expected text, received {type(text).__name__}")
    answer = _ANSWER_PREFIX.search(text)
    if answer:
        tail = _scores(text[answer.end() :])
        if tail:
            return Verdict(tail[0], text=text)
    scores = _scores(text)
    if not scores:
        return Verdict(0, text=text)
    return Verdict(scores[-1], text=text)


def _scores(text: str) -> list[int]:
    out = []
    for m in _PHRASE.finditer(text):
        score = 1 if m.group("word").lower() == "good" else -1
        if m.group("neg"):
            score = -score
        out.append(score)
    return out
