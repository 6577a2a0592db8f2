"""Simulated-teacher noise: B-Pref's scripted teachers (Lee et al., 2021), adapted to per-step verdicts.

Applied in this order to the oracle's judgement (score, progress) of a query:

1. ``myopic``: judge only the latest step of the window (``previous -> after``), not the
   whole motion since the reference state (done by the oracle before it judges).
2. ``equal``: neutral when ``|progress|`` is under this threshold (metres; events always count).
3. ``skip``: abstain with probability ``skip``, and always when ``|progress| < skip_below``.
4. ``stochastic``: sample good with probability ``sigmoid(stochastic * progress)`` (``stochastic``
   is B-Pref's rationality ``beta``, per metre; 0 = off); ties (progress 0) stay neutral.
5. ``mistake``: flip a non-neutral verdict with probability ``mistake``.
6. ``delay``: the verdict arrives ``delay`` steps late, like a person's: a query gets the verdict
   of the latest earlier query of its env that is at least ``delay`` steps old (neutral while
   none is); verdicts still pending when an episode ends are lost.

All draws come from one ``random.Random(seed)``; what noise did is in ``Verdict.info``
(``flipped``, ``skipped``, ``equal``, ``sampled``, ``delayed``, ``pending``: counts summed in
the run's metrics) and in the verdict's text.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from lafite_core.options import BOUNDS, check_fields, option
from lafite_core.values import Query


@dataclass
class Noise:
    """Combinable noise models; the defaults add none.

    Example:
        >>> n = Noise(mistake=1.0)
        >>> n.apply(None, 1, "closer", 0.02)[:2]
        (-1, 'flipped by noise: closer')
    """

    mistake: float = option(0.0, ge=0, le=1)
    """Probability of flipping a good or bad verdict (and, with advice, each advised axis, unless
    ``advice_mistake`` says otherwise)."""
    advice_mistake: float | None = option(None, ge=0, le=1)
    """Probability of flipping each advised axis (``None``: ``mistake``'s): noisy advice with exact
    verdicts, or the reverse."""
    skip: float = option(0.0, ge=0, le=1)
    """Probability of abstaining (neutral)."""
    skip_below: float = option(0.0, ge=0)
    """Always abstain when the progress is under this many metres (events always count)."""
    equal: float = option(0.0, ge=0)
    """Neutral when the progress is under this many metres."""
    myopic: bool = False
    """Judge only the latest step of the window, not the motion since the reference state."""
    stochastic: float = option(0.0, ge=0)
    """Rationality beta per metre: good with probability sigmoid(beta * progress); 0: off."""
    delay: int = option(0, ge=0)
    """Steps a verdict arrives late (the latest earlier verdict of the env at least this old)."""
    gives_advice: bool = True
    """Give corrective advice when the run uses it (``feedback.advice`` not ``off``); ``False``: a
    teacher that only judges, beside an advice pass that then learns from the model's advice or none."""
    seed: int = 0
    """Seed of the noise's random draws."""
    rng: random.Random = field(init=False, repr=False)
    advice_rng: random.Random = field(init=False, repr=False)
    pending: dict[int, deque[tuple[int, int, str]]] = field(init=False, repr=False)
    episode: dict[int, int] = field(init=False, repr=False)
    """Per env, the run step its current episode started at (``Query.step`` minus the episode step)."""

    def __post_init__(self) -> None:
        check_fields(self, "feedback.options", BOUNDS)
        self.rng = random.Random(self.seed)
        self.advice_rng = random.Random(self.seed + 1)  # its own draws: the verdicts' noise is the same with advice
        self.pending = {}
        self.episode = {}

    def apply(self, q: Query | None, score: int, reason: str, progress: float) -> tuple[int, str, dict[str, Any]]:
        """Noisy ``(score, reason, info)`` for the oracle's judgement of query ``q``."""
        info: dict[str, Any] = {}
        if self.equal and score != 0 and abs(progress) < self.equal:
            score, reason, info["equal"] = 0, f"equal (|progress| {abs(progress):.4f} < {self.equal}): {reason}", 1
        if self.skip or self.skip_below:
            if abs(progress) < self.skip_below or (self.skip and self.rng.random() < self.skip):
                return 0, f"skipped by noise: {reason}", {**info, "skipped": 1}
        if self.stochastic and progress != 0 and "equal" not in info:
            p_good = 1.0 / (1.0 + math.exp(-max(min(self.stochastic * progress, 50.0), -50.0)))
            sampled = 1 if self.rng.random() < p_good else -1
            reason = f"sampled {'good' if sampled > 0 else 'bad'} (p_good {p_good:.2f}): {reason}"
            score, info["sampled"] = sampled, 1
        if self.mistake and score != 0 and self.rng.random() < self.mistake:
            score, reason, info["flipped"] = -score, f"flipped by noise: {reason}", 1
        if self.delay and q is not None:
            return self._delayed(q, score, reason, info)
        return score, reason, info

    def advise(self, advice: tuple[int, int, int, int] | None) -> tuple[tuple[int, int, int, int] | None, int]:
        """``advice`` with each advised axis flipped with probability ``advice_mistake`` (else
        ``mistake``); and how many were."""
        p = self.mistake if self.advice_mistake is None else self.advice_mistake
        if advice is None or not p:
            return advice, 0
        flips = [v != 0 and self.advice_rng.random() < p for v in advice]
        noisy = tuple(-v if f else v for v, f in zip(advice, flips))
        return noisy, sum(flips)  # type: ignore[return-value]

    def _delayed(self, q: Query, score: int, reason: str, info: dict[str, Any]) -> tuple[int, str, dict[str, Any]]:
        env, step = q.env_index, q.transition.after.step
        queue = self.pending.setdefault(env, deque())
        start = q.step - step  # constant within one episode of one env, whatever steps are asked about
        if self.episode.get(env) != start:  # a new episode: what was pending is lost
            queue.clear()
        self.episode[env] = start
        queue.append((step, score, reason))
        due = None
        while queue and step - queue[0][0] >= self.delay:
            due = queue.popleft()
        if due is None:
            return 0, f"pending (verdict arrives {self.delay} steps late)", {**info, "pending": 1}
        return due[1], f"delayed from episode step {due[0]}: {due[2]}", {**info, "delayed": 1}

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.getstate(), "advice_rng": self.advice_rng.getstate()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.setstate(state["rng"])
        if "advice_rng" in state:  # runs saved before advice have none
            self.advice_rng.setstate(state["advice_rng"])
