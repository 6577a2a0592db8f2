"""A feedback model's advice (``feedback.model`` with ``feedback.advice`` on): :class:`AdviceLearner`
learns the teacher's advice beside its verdicts, so the queries the model answers carry advice too;
:func:`sure_classes`, the rule by which an ensemble gives a class (a verdict, an axis's sign) or 0."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from lafite_core.feedback.model import CLASSES, FeedbackModel

if TYPE_CHECKING:
    from lafite_core.feedback.ask_options import AskOptions


def sure_classes(probs: np.ndarray, options: AskOptions) -> tuple[np.ndarray, np.ndarray]:
    """From an ensemble's probabilities (members, n, 3): per row the class of :data:`CLASSES` it
    gives (0 below ``confidence``, or where a member would give another with ``agree``) and the
    mean top probability."""
    mean = probs.mean(axis=0)
    top = mean.argmax(axis=1)
    conf = mean[np.arange(probs.shape[1]), top]
    sure = conf >= options.confidence
    if options.agree:
        sure &= (probs.argmax(axis=2) == top).all(axis=0)
    return np.where(sure, np.asarray(CLASSES)[top], 0).astype(np.int64), conf


def retrain_due(n: int, fitted_at: int, options: AskOptions) -> bool:
    """Whether ``n`` answers have grown enough since the fit on ``fitted_at`` of them: by
    ``retrain_every``, or by ``retrain_growth`` of them when that is more."""
    return n > 0 and n - fitted_at >= max(options.retrain_every, options.retrain_growth * fitted_at)


class AdviceLearner:
    """The teacher's advice learned beside its verdicts: one feedback model per action axis, each
    answer's sign on that axis its class (-1, 0, +1: the classes a verdict model learns), retrained
    on the verdicts' rule (``retrain_every`` / ``retrain_growth``, counted in answers with advice)."""

    def __init__(self, models: list[FeedbackModel], options: AskOptions) -> None:
        self.models, self.options = models, options
        self.x: list[list[float]] = []
        self.y: list[list[int]] = []
        self.fitted_at = 0

    def add(self, x: np.ndarray, advice: Sequence[int]) -> None:
        self.x.append([float(v) for v in x])
        self.y.append([CLASSES.index(int(s)) for s in advice])

    def grown(self) -> bool:
        return retrain_due(len(self.y), self.fitted_at, self.options)

    def fit(self) -> None:
        x, y = np.asarray(self.x, dtype=np.float32), np.asarray(self.y, dtype=np.int64)
        for axis, model in enumerate(self.models):
            model.fit(x, y[:, axis])
        self.fitted_at = len(self.y)

    def predict(self, x: np.ndarray, ready: bool = True) -> list[tuple[int, ...] | None]:
        """Per row the advice (per axis the sure class, else 0), ``None`` where no axis is sure or
        before the first fit (or when not ``ready``: the verdicts' warm-up)."""
        if not ready or not self.fitted_at:
            return [None] * len(x)
        signs = np.stack([sure_classes(m.predict(x), self.options)[0] for m in self.models], axis=1)
        return [tuple(int(s) for s in row) if row.any() else None for row in signs]

    def state_dict(self) -> dict[str, Any]:
        return {
            "x": np.asarray(self.x, dtype=np.float32),
            "y": np.asarray(self.y, dtype=np.int64),
            "fitted_at": self.fitted_at,
            "models": [m.state_dict() for m in self.models],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.x = [[float(v) for v in row] for row in state["x"]]
        self.y = [[int(v) for v in row] for row in state["y"]]
        self.fitted_at = int(state["fitted_at"])
        for model, saved in zip(self.models, state["models"], strict=True):
            model.load_state_dict(saved)
