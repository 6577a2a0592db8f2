"""The typed hand-offs of a training run: what :func:`~lafite_core.training.train.train` builds
(:class:`Run`, which :meth:`LafiteRunner.attach <lafite_core.training.runner.LafiteRunner.attach>`
takes) and what it returns (:class:`RunResult`, which ``lafite train`` and ``lafite compare`` read
by attribute).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lafite_core.config import Config
    from lafite_core.feedback.loop import FeedbackLoop
    from lafite_core.feedback.sources import FeedbackSource

OUTCOMES = ("evaluated", "trained", "stopped", "failing", "interrupted")


@dataclass
class Run:
    """One run's parts, built before its first step and closed (files, envs, teacher) after its last."""

    cfg: Config
    out: Path
    """The run directory."""
    source: FeedbackSource | None
    """The teacher (``None``: no feedback)."""
    scheduler: Any
    """Says when a query exists (``None`` without a teacher)."""
    loop: FeedbackLoop
    venv: Any
    """The :class:`~lafite_core.envs.vector_env.PandaVectorEnv` the workers step."""
    env_kwargs: dict[str, Any]
    """The keyword arguments each env was made with (the evaluation makes its envs with them)."""
    env: Any
    """The rsl-rl adapter (:class:`~lafite_core.training.rsl_env.LafiteRslEnv`) over ``venv`` and ``loop``."""
    runner: Any
    """The :class:`~lafite_core.training.runner.LafiteRunner` that trains it."""
    metrics: csv.DictWriter
    """Writes ``metrics.csv``'s rows."""
    metrics_file: IO[str]
    rsl_log: IO[str]
    """``rsl_rl.log``: what rsl-rl prints."""
    resumed: dict[str, Any] = field(default_factory=dict)
    """What ``resume.pt`` held (``wall_s``, ``worker_restarts``, ``last_row`` ...), or ``{}`` for a fresh run."""


@dataclass
class RunResult:
    """How a run ended, and its evaluation.

    Example:
        >>> r = RunResult("interrupted", {"iteration": 3}, reason="SIGINT", resumable=True)
        >>> r.outcome, r.finished, r.success_rate
        ('interrupted', False, None)
    """

    outcome: str
    """``evaluated`` (``eval.json`` written), ``trained`` (all steps, no evaluation asked), ``stopped``
    (a source's StopTraining, e.g. a person quit, or an ``until`` schedule), ``failing`` (the
    teacher's error rate passed ``feedback.max_error_rate``) or ``interrupted`` (SIGINT / SIGTERM)."""
    final_metrics: dict[str, Any]
    """The last ``metrics.csv`` row (``{}`` when no iteration finished)."""
    eval: dict[str, Any] | None = None
    """``eval.json``'s content, when evaluated."""
    reason: str | None = None
    """Why it ended early: the source's message, the error-rate line, or the signal's name."""
    resumable: bool = False
    """``lafite train --resume`` can continue it (a checkpoint is there and the end was not the plan)."""
    teacher_errors: int = 0
    """Queries the teacher failed over the whole run (resumed parts included)."""
    first_teacher_error: str | None = None

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"RunResult.outcome: expected one of {OUTCOMES}, received {self.outcome!r}")

    @property
    def finished(self) -> bool:
        """All its steps trained (evaluated or not)."""
        return self.outcome in ("evaluated", "trained")

    @property
    def success_rate(self) -> float | None:
        """The evaluation's success rate (``None`` when not evaluated)."""
        return None if self.eval is None else self.eval.get("success_rate")
