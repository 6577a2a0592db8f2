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


_SENTENCE = re.compile(r"[^.!?\n]+(?:[.!?]+|\n|$)")
_INSTEAD = re.compile(r"\b(?:rather than|instead of|as opposed to)\s+(?:a\s+|an\s+)?$", re.IGNORECASE)
_BUT = re.compile(r"\b(?:but|however|yet|although|though|overall|actually)\b", re.IGNORECASE)
_YES = re.compile(r"^\W*(?:yes|yeah|yep|correct|indeed|it is|it was)\b", re.IGNORECASE)
_NO = re.compile(r"^\W*(?:no|nope|not really|it is not|it isn't|it was not|it wasn't)\b", re.IGNORECASE)


def parse_verdict(text: str) -> Verdict:
    """Parse a teacher's reply into a :class:`Verdict`; it never guesses a sign.

    Recognises "good move" / "bad move" (also "motion", "action", "step"), any case and
    punctuation; a negation flips it ("not a good move" is bad), as does a contrast ("a good
    move rather than a bad one"). An explicit ``Answer: ...`` wins. Otherwise the last sentence
    that states a verdict decides: within it, a later clause after "but" / "however" overrides an
    earlier one, and two opposite verdicts with nothing to rank them give 0. A question states
    nothing ("Is this a good move? No." is bad: the answer that follows decides).

    Example:
        >>> parse_verdict("Good move!").score
        1
        >>> parse_verdict("This is not a good move.").score
        -1
        >>> parse_verdict("A good move rather than a bad move.").score
        1
        >>> parse_verdict("Is it a good move? No.").score
        -1
        >>> parse_verdict("good move and bad move").score
        0
    """
    if not isinstance(text, str):
        return Verdict(0, text=repr(text), error=f"expected text, received {type(text).__name__}")
    answer = _ANSWER_PREFIX.search(text)
    if answer:
        tail = _scores(text[answer.end() :])
        if tail:
            return Verdict(tail[0][0], text=text)  # the answer's own phrase, not a later aside
    decided: int | None = None
    question = 0
    for m in _SENTENCE.finditer(text):
        sentence = m.group(0)
        found = _scores(sentence)
        if sentence.rstrip().endswith("?"):
            question = _sentence_score(sentence) if found else 0
            continue
        if found:
            decided = _sentence_score(sentence)
        elif question and _NO.search(sentence):
            decided = -question
        elif question and _YES.search(sentence):
            decided = question
        question = 0
    return Verdict(decided or 0, text=text)


def why_neutral(text: str) -> str:
    """Which rule of :func:`parse_verdict` makes ``text`` neutral, in words (for error messages).

    Example:
        >>> why_neutral("I cannot tell.")
        'it says neither "good move" nor "bad move"'
        >>> why_neutral("Is it a good move?")
        'its only verdict is a question, with no yes or no after it'
        >>> why_neutral("A good move and a bad move.")
        'its last verdict says both a good and a bad move, with no "but" or "Answer:" to rank them'
    """
    if not _scores(text):
        return 'it says neither "good move" nor "bad move"'
    stated = [
        m.group(0) for m in _SENTENCE.finditer(text) if _scores(m.group(0)) and not m.group(0).rstrip().endswith("?")
    ]
    if not stated:
        return "its only verdict is a question, with no yes or no after it"
    if _sentence_score(stated[-1]) == 0:
        return 'its last verdict says both a good and a bad move, with no "but" or "Answer:" to rank them'
    return "its verdicts cancel out"


def _sentence_score(sentence: str) -> int:
    """One sentence's verdict: its phrases' common sign, the clause after a "but", or 0."""
    found = _scores(sentence)
    signs = {score for score, _, _ in found}
    if len(signs) == 1:
        return found[0][0]
    if not found:
        return 0
    # opposite verdicts: a "but"-like word after the first one ranks the last clause higher
    first_end = found[0][1]
    last_start = found[-1][2]
    return found[-1][0] if _BUT.search(sentence[first_end:last_start]) else 0


def _scores(text: str) -> list[tuple[int, int, int]]:
    """(score, end, start) of each verdict phrase, negations and contrasts applied."""
    out = []
    for m in _PHRASE.finditer(text):
        score = 1 if m.group("word").lower() == "good" else -1
        if m.group("neg"):
            score = -score
        if _INSTEAD.search(text[: m.start()]):
            score = -score  # "rather than a bad move" speaks for a good one
        out.append((score, m.end(), m.start()))
    return out


_WORD = re.compile(r"[^a-z]")


def _side(token: str) -> str | None:
    """``"good"`` / ``"bad"`` when ``token`` begins (or is the start of) that word, e.g. " Good", "b"."""
    t = _WORD.sub("", token.lower())
    if not t:
        return None
    for word in ("good", "bad"):
        if word.startswith(t) or t.startswith(word):
            return word
    return None


def answer_probabilities(logprobs: object) -> tuple[float, float, int] | None:
    """``(P(good), P(bad), position)`` at the answer's first token that starts "good" or "bad".

    ``logprobs`` is a choice's ``logprobs`` object in either format servers use: the Chat
    Completions one (``{"content": [{"token", "logprob", "top_logprobs": [...]}, ...]}``: OpenAI,
    vLLM, llama.cpp's server) or the legacy completions one (``{"tokens", "token_logprobs",
    "top_logprobs": [{token: logprob}, ...]}``: llama-cpp-python). At the first position where the
    sampled token or one of its alternatives starts either word, the probabilities of the
    alternatives on each side are summed; a side with no listed alternative gets the smallest
    listed probability (an upper bound). ``None`` when there are no log-probabilities, or no
    position mentions either word.

    Example:
        >>> lp = {"content": [{"token": "good", "logprob": -0.1,
        ...        "top_logprobs": [{"token": "good", "logprob": -0.1}, {"token": "bad", "logprob": -2.4}]}]}
        >>> [round(x, 3) for x in answer_probabilities(lp)]
        [0.905, 0.091, 0]
    """
    import math

    positions: list[list[tuple[str, float]]] = []
    if isinstance(logprobs, dict) and isinstance(logprobs.get("content"), list):
        for entry in logprobs["content"]:
            if not isinstance(entry, dict):
                continue
            tops = entry.get("top_logprobs") or []
            alts = {str(a.get("token", "")): float(a.get("logprob", -math.inf)) for a in tops}
            alts.setdefault(str(entry.get("token", "")), float(entry.get("logprob", -math.inf)))
            positions.append(list(alts.items()))
    elif isinstance(logprobs, dict) and isinstance(logprobs.get("tokens"), list):
        chosen = zip(logprobs["tokens"], logprobs.get("token_logprobs") or [], strict=False)
        for k, (tok, lp) in enumerate(chosen):
            top = (logprobs.get("top_logprobs") or [])[k : k + 1]
            alts = {str(t): float(v) for t, v in (top[0] or {}).items()} if top and top[0] else {}
            alts.setdefault(str(tok), float(lp if lp is not None else -math.inf))
            positions.append(list(alts.items()))
    for k, options in enumerate(positions):
        sides = [(_side(tok), lp) for tok, lp in options]
        if any(side for side, _ in sides):
            good = sum(math.exp(lp) for side, lp in sides if side == "good")
            bad = sum(math.exp(lp) for side, lp in sides if side == "bad")
            # a side missing from the top alternatives is at most as likely as the least likely listed one
            floor = min(math.exp(lp) for _, lp in sides)
            return good or floor, bad or floor, k
    return None
