"""The reward rule and the teacher's weight over training.

:func:`combine_rewards` is the paper's ``r = r_env + w * score``; :class:`WeightSchedule`
(``feedback.weight_schedule``) anneals ``w`` over the run. :class:`~lafite_core.feedback.loop.FeedbackLoop`
applies both (and ``feedback.credit``); both are importable from :mod:`lafite_core.feedback.loop` too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

CREDITS = ("queried_step", "spread")
"""Valid ``feedback.credit`` values: credit the queried step (the paper), or spread a verdict over
the steps since the env's previous query."""


def combine_rewards(env_rewards: np.ndarray, scores: np.ndarray, weight: float) -> np.ndarray:
    """``r = r_env + weight * r_feedback`` (the paper's rule).

    Example:
        >>> combine_rewards(np.array([0.0, 100.0]), np.array([1, -1]), 1.0).tolist()
        [1.0, 99.0]
    """
    return env_rewards.astype(np.float32) + np.float32(weight) * scores.astype(np.float32)


@dataclass(frozen=True)
class WeightSchedule:
    """The teacher's weight over training: ``weight`` until ``start``, ``final`` from ``end``.

    ``start`` and ``end`` are fractions of the run; in between ``shape`` (``linear`` or
    ``cosine``) interpolates. The default keeps ``weight`` constant.

    Example:
        >>> ws = WeightSchedule(final=0.0, start=0.5, end=1.0)
        >>> [ws.factor(f) for f in (0.0, 0.5, 0.75, 1.0)]
        [1.0, 1.0, 0.5, 0.0]
    """

    final: float = 1.0
    """Factor of ``feedback.weight`` at the end (0: teacher off)."""
    start: float = 0.0
    end: float = 1.0
    shape: str = "linear"

    @classmethod
    def from_dict(cls, options: dict[str, Any]) -> WeightSchedule:
        valid = {"final", "start", "end", "shape"}
        unknown = set(options) - valid
        if unknown:
            raise ValueError(
                f"feedback.weight_schedule: unknown key(s) {sorted(unknown)}; valid keys are {sorted(valid)}"
            )
        for key in ("final", "start", "end"):
            v = options.get(key, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 or (key != "final" and v > 1):
                what = ">= 0" if key == "final" else "in [0, 1] (a fraction of training)"
                raise ValueError(f"feedback.weight_schedule.{key}: must be a number {what}, received {v!r}")
        if options.get("shape", "linear") not in ("linear", "cosine"):
            raise ValueError(
                f"feedback.weight_schedule.shape: expected linear or cosine, received {options['shape']!r}"
            )
        ws = cls(
            final=float(options.get("final", 1.0)),
            start=float(options.get("start", 0.0)),
            end=float(options.get("end", 1.0)),
            shape=str(options.get("shape", "linear")),
        )
        if ws.end < ws.start:
            raise ValueError(f"feedback.weight_schedule: end ({ws.end}) must be >= start ({ws.start})")
        return ws

    def factor(self, f: float) -> float:
        if f <= self.start:
            return 1.0
        if f >= self.end:
            return self.final
        x = (f - self.start) / (self.end - self.start)
        if self.shape == "cosine":
            x = (1 - math.cos(math.pi * x)) / 2
        return 1.0 + (self.final - 1.0) * x
