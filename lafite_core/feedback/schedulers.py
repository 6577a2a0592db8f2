"""Query schedules: which envs the teacher is asked about at a step.

A scheduler sees the step, each env's scene and phase, and the policy's statistics; never the
teacher's answers. ``select`` returns one boolean per env, or ``(booleans, reasons)`` where
``reasons[i]`` (a short string) is logged with the query as ``schedule_reason``.

Built in (``feedback.schedule.name``):

* ``every_k``: each env every ``k`` steps of its episode and at its last step (the paper, k = 4).
* ``budget``: ``budget`` queries spread over training, at a ``constant``, ``decreasing`` or
  ``increasing`` rate; the env that waited longest is asked first.
* ``phase_change``: when an env's phase (approach / grasp / lift ...) changes, at most once every
  ``min_gap`` steps, and at least every ``k`` steps if ``k`` is set.
* ``uncertainty``: when the policy is unsure (``signal``: the change of the value estimate since
  the env's previous step, or the surprise ``-log pi(a|s)`` of the sampled action), for the
  ``rate`` most uncertain env-steps (a running quantile that follows the scores' drift): ``rate``
  on average, never more; with ``max_gap``, also any env not asked for ``max_gap`` steps.
* ``warmup_then_stop``: ``every_k`` until ``stop_after`` env steps, then never.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from lafite_core.options import SCHEDULE, check_fields, declare_options, option
from lafite_core.values import SceneState

log = logging.getLogger("lafite.schedulers")


@dataclass(frozen=True)
class ScheduleContext:
    """What a scheduler may look at when it decides.

    Attributes:
        step: global vector-env step (0-based, counts steps of all envs together once).
        episode_steps: per env, steps taken in its current episode, this step included.
        scenes: per env, the scene after this step (final scene when the episode ended).
        done: per env, whether the episode ended at this step.
        phases: per env, the task phase of ``scenes[i]`` (``TaskSpec.phase``).
        total_steps: planned vector-env steps of the whole run (0 when unknown).
        policy: per-env statistics of the policy at this step: ``value`` (critic estimate of the
            state the action was taken in) and ``log_prob`` (of the sampled action), when the
            training loop provides them.
        available: per env, whether it can be asked this step (its worker did not crash, no
            question about it is in flight); the loop never asks the others, so a scheduler
            that counts what it asks (a budget) picks among these. ``None``: every env.
    """

    step: int
    episode_steps: np.ndarray
    scenes: list[SceneState]
    done: np.ndarray
    phases: list[str] = field(default_factory=list)
    total_steps: int = 0
    policy: dict[str, np.ndarray] = field(default_factory=dict)
    available: np.ndarray | None = None


class Scheduler(ABC):
    """When to ask. Subclasses implement :meth:`select`; a factory ``make(num_envs, options)``
    registered with ``register_schedulers`` builds one per run (see :func:`every_k`)."""

    @abstractmethod
    def select(self, ctx: ScheduleContext) -> Any:
        """Boolean array, one entry per env (ask the teacher about it now), or ``(array, reasons)``."""

    def expected_queries(self, num_envs: int, steps: int, horizon: int) -> int | None:
        """About how many queries a run of ``steps`` vector steps asks (all envs together), said
        before training starts; ``None`` when it depends on the run (e.g. on the policy)."""
        return None

    def state_dict(self) -> dict[str, Any]:
        """State to carry across ``lafite train --resume`` (budgets used, running windows)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""


class _Gaps:
    """Per env: steps since its last query (or since its episode began)."""

    def __init__(self, num_envs: int) -> None:
        self.since = np.zeros(num_envs, dtype=np.int64)

    def tick(self) -> None:
        self.since += 1

    def asked(self, mask: np.ndarray, done: np.ndarray) -> None:
        self.since[mask | done] = 0


class EveryK(Scheduler):
    """Ask about each env every ``k`` steps of its episode (and at its last step).

    Example:
        >>> s = EveryK(num_envs=2, k=4)
        >>> ctx = ScheduleContext(step=3, episode_steps=np.array([4, 3]), scenes=[], done=np.array([False, True]))
        >>> s.select(ctx)[0].tolist()
        [True, True]
    """

    def __init__(self, num_envs: int, k: int = 4, at_episode_end: bool = True) -> None:
        EveryKOptions(k, at_episode_end)  # the same checks as from a config
        self.k = k
        self.at_episode_end = bool(at_episode_end)

    def expected_queries(self, num_envs: int, steps: int, horizon: int) -> int | None:
        episodes = steps // horizon
        ends = episodes if self.at_episode_end and horizon % self.k else 0  # last steps that are not k-th
        return num_envs * (steps // self.k + ends)

    def select(self, ctx: ScheduleContext) -> tuple[np.ndarray, list[str]]:
        periodic = (ctx.episode_steps % self.k) == 0
        ask = periodic | ctx.done if self.at_episode_end else periodic
        return ask, ["every_k" if p else "episode_end" for p in periodic]


class Budget(Scheduler):
    """``budget`` queries over the run; cumulative target ``budget * F(progress)``.

    ``F`` is ``f`` (constant rate), ``1 - (1 - f)^2`` (decreasing: twice the mean rate at the
    start, none at the end) or ``f^2`` (increasing). Needs the run's planned length.
    """

    def __init__(self, num_envs: int, budget: int, profile: str = "constant", min_gap: int = 1) -> None:
        BudgetOptions(budget, profile, min_gap)
        self.budget = budget
        self.profile = profile
        self.min_gap = min_gap
        self.used = 0
        self.gaps = _Gaps(num_envs)

    def expected_queries(self, num_envs: int, steps: int, horizon: int) -> int | None:
        return self.budget

    def target(self, f: float) -> float:
        f = min(max(f, 0.0), 1.0)
        shape = {"constant": f, "decreasing": 1 - (1 - f) ** 2, "increasing": f * f}[self.profile]
        return self.budget * shape

    def select(self, ctx: ScheduleContext) -> tuple[np.ndarray, list[str]]:
        if ctx.total_steps <= 0:
            raise ValueError("the budget scheduler needs the run's planned length (ScheduleContext.total_steps)")
        self.gaps.tick()
        allowance = min(int(self.target((ctx.step + 1) / ctx.total_steps)) - self.used, self.budget - self.used)
        ask = np.zeros(len(ctx.done), dtype=bool)
        free = self.gaps.since >= self.min_gap
        eligible = np.flatnonzero(free if ctx.available is None else free & ctx.available)
        if allowance > 0 and eligible.size:
            order = eligible[np.argsort(-self.gaps.since[eligible], kind="stable")]
            ask[order[:allowance]] = True
        self.used += int(ask.sum())
        self.gaps.asked(ask, ctx.done)
        return ask, [f"budget {self.used}/{self.budget}"] * len(ask)

    def state_dict(self) -> dict[str, Any]:
        return {"used": self.used}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.used = int(state["used"])


class PhaseChange(Scheduler):
    """Ask when an env's phase changes (at most every ``min_gap`` steps), and every ``k`` steps if set."""

    def __init__(self, num_envs: int, k: int | None = None, min_gap: int = 1) -> None:
        PhaseChangeOptions(k, min_gap)
        self.k = k
        self.min_gap = min_gap
        self.last: list[str | None] = [None] * num_envs
        self.gaps = _Gaps(num_envs)

    def select(self, ctx: ScheduleContext) -> tuple[np.ndarray, list[str]]:
        if len(ctx.phases) != len(ctx.done):
            raise ValueError("the phase_change scheduler needs each env's phase (ScheduleContext.phases)")
        self.gaps.tick()
        ask = np.zeros(len(ctx.done), dtype=bool)
        reasons = [""] * len(ask)
        for i, phase in enumerate(ctx.phases):
            if self.last[i] is None:
                self.last[i] = phase
            if phase != self.last[i] and self.gaps.since[i] >= self.min_gap:
                ask[i], reasons[i] = True, f"phase {self.last[i]} -> {phase}"
                self.last[i] = phase
            elif self.k is not None and self.gaps.since[i] >= self.k:
                ask[i], reasons[i] = True, f"{self.k} steps in {phase}"
        self.gaps.asked(ask, ctx.done)
        for i in np.flatnonzero(ctx.done):
            self.last[int(i)] = None
        return ask, reasons


class Uncertainty(Scheduler):
    """Ask about the env-steps where the policy is least sure, ``rate`` of them on average.

    A score per env and step (``signal``) is compared with a quantile of the last ``window``
    scores; a token bucket (``rate * num_envs`` tokens per step, one per query) caps the rate.
    ``value_change`` is ``|V(s_t) - V(s_t-1)|``: estimates of consecutive states that disagree
    (none at an episode's first step); ``surprise`` is ``-log pi(a_t|s_t)``.

    The scores drift while the policy trains (the value change with the critic: docs/results.md,
    "Why uncertainty asked less and taught nothing"), so a fixed ``1 - rate`` quantile of a
    lagging window asks too seldom or too often. Unspent tokens are therefore kept (up to
    ``num_envs / rate``, asking every env for ``1 / rate`` steps) and lower the threshold as they
    pile up: the quantile is taken at ``1 - rate * max(1, tokens / num_envs)``. Queries never
    exceed the tokens, so a run asks at most ``rate`` per env-step and, unless ``min_gap``
    forbids it, about that many.

    ``max_gap`` (optional): an env not asked for ``max_gap`` steps of its episode is asked
    whatever its score (longest waiting first, with the same tokens), so every episode gets
    about ``horizon / max_gap`` queries or more.
    """

    def __init__(
        self,
        num_envs: int,
        rate: float = 0.0625,
        signal: str = "value_change",
        window: int = 4096,
        min_gap: int = 1,
        max_gap: int | None = None,
    ) -> None:
        UncertaintyOptions(rate, signal, window, min_gap, max_gap)
        self.rate = float(rate)
        self.signal = signal
        self.window: deque[float] = deque(maxlen=window)
        self.min_gap = min_gap
        self.max_gap = max_gap
        self.num_envs = num_envs
        self.max_tokens = num_envs / self.rate
        self.tokens = 0.0
        self.prev_value: np.ndarray | None = None
        self.gaps = _Gaps(num_envs)

    def expected_queries(self, num_envs: int, steps: int, horizon: int) -> int | None:
        return int(self.rate * num_envs * steps)  # at most

    def score(self, ctx: ScheduleContext) -> np.ndarray:
        if self.signal == "surprise":
            if "log_prob" not in ctx.policy:
                raise ValueError("the uncertainty scheduler (signal surprise) needs the policy's log_prob")
            return -np.asarray(ctx.policy["log_prob"], dtype=np.float64).reshape(-1)
        if "value" not in ctx.policy:
            raise ValueError("the uncertainty scheduler (signal value_change) needs the policy's value estimates")
        value = np.asarray(ctx.policy["value"], dtype=np.float64).reshape(-1)
        prev = value if self.prev_value is None else self.prev_value
        score = np.abs(value - prev)
        score[ctx.episode_steps <= 1] = 0.0  # no previous estimate in this episode
        self.prev_value = value
        return score

    def threshold(self) -> float:
        """The score an env-step must exceed now: a quantile of the window, lower when tokens pile up."""
        if len(self.window) < 16:
            return -np.inf
        level = min(1.0, self.rate * max(1.0, self.tokens / self.num_envs))
        return float(np.quantile(self.window, 1 - level))

    def select(self, ctx: ScheduleContext) -> tuple[np.ndarray, list[str]]:
        score = self.score(ctx)
        self.gaps.tick()
        self.tokens = min(self.tokens + self.rate * len(score), self.max_tokens)
        threshold = self.threshold()
        scored = ctx.episode_steps > 1 if self.signal == "value_change" else np.ones(len(score), dtype=bool)
        self.window.extend(float(s) for s in score[scored])
        ask = np.zeros(len(score), dtype=bool)
        eligible = (self.gaps.since >= self.min_gap) & (True if ctx.available is None else ctx.available)
        waited = eligible & (self.gaps.since >= self.max_gap) if self.max_gap is not None else ask.copy()
        overdue = np.flatnonzero(waited)
        overdue = overdue[np.argsort(-self.gaps.since[overdue], kind="stable")]
        cand = np.flatnonzero(eligible & ~waited & (score > threshold))
        order = np.concatenate([overdue, cand[np.argsort(-score[cand], kind="stable")]])
        n = min(int(self.tokens), order.size)
        if n:
            ask[order[:n]] = True
            self.tokens -= n
        reasons = [
            f"{self.signal} {s:.3g}; {g} steps since asked" if w else f"{self.signal} {s:.3g} > {threshold:.3g}"
            for s, g, w in zip(score, self.gaps.since, waited)
        ]
        self.gaps.asked(ask, ctx.done)
        return ask, reasons

    def state_dict(self) -> dict[str, Any]:
        return {"window": list(self.window), "tokens": self.tokens}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.window.extend(state["window"])
        self.tokens = float(state["tokens"])


class WarmupThenStop(EveryK):
    """``every_k`` until ``stop_after`` env steps (all envs together), then no teacher at all."""

    def __init__(self, num_envs: int, stop_after: int, k: int = 4, at_episode_end: bool = True) -> None:
        super().__init__(num_envs, k, at_episode_end)
        WarmupThenStopOptions(k=k, at_episode_end=at_episode_end, stop_after=stop_after)
        self.stop_after = stop_after
        self.num_envs = num_envs
        self.stopped = False

    def expected_queries(self, num_envs: int, steps: int, horizon: int) -> int | None:
        return super().expected_queries(num_envs, min(steps, -(-self.stop_after // num_envs)), horizon)

    def select(self, ctx: ScheduleContext) -> tuple[np.ndarray, list[str]]:
        if ctx.step * self.num_envs >= self.stop_after:
            if not self.stopped:
                log.info("warmup_then_stop: teacher off after %d env steps", ctx.step * self.num_envs)
                self.stopped = True
            return np.zeros(len(ctx.done), dtype=bool), ["stopped"] * len(ctx.done)
        ask, reasons = super().select(ctx)
        return ask, [f"warmup {r}" for r in reasons]


# The options of each built-in scheduler (``feedback.schedule``, besides ``name``), declared once:
# ``lafite plugins --json`` shows them and the factories below parse them.


@dataclass(frozen=True)
class _Checked:
    def __post_init__(self) -> None:
        check_fields(self, "feedback.schedule", SCHEDULE)  # built in code, held to the same bounds


@dataclass(frozen=True)
class EveryKOptions(_Checked):
    k: int = option(4, ge=1)
    """Ask about each env every ``k`` steps of its episode."""
    at_episode_end: bool = True
    """Also ask at an episode's last step."""


@dataclass(frozen=True)
class BudgetOptions(_Checked):
    budget: int = option(ge=0)
    """Queries over the whole run (all envs together)."""
    profile: str = option("constant", choices=("constant", "decreasing", "increasing"))
    """Their rate over training."""
    min_gap: int = option(1, ge=1)
    """Steps between two queries of one env, at least."""


@dataclass(frozen=True)
class PhaseChangeOptions(_Checked):
    k: int | None = option(None, ge=1)
    """Also ask every ``k`` steps within a phase (``None``: only at changes)."""
    min_gap: int = option(1, ge=1)
    """Steps between two queries of one env, at least."""


@dataclass(frozen=True)
class UncertaintyOptions(_Checked):
    rate: float = option(0.0625, gt=0, le=1)
    """Queries per env-step, on average and at most."""
    signal: str = option("value_change", choices=("value_change", "surprise"))
    """The policy's uncertainty: the change of its value estimate, or ``-log pi(a|s)``."""
    window: int = option(4096, ge=16)
    """Recent scores the quantile is taken over."""
    min_gap: int = option(1, ge=1)
    """Steps between two queries of one env, at least."""
    max_gap: int | None = option(None, ge=1)
    """Ask any env not asked for this many steps of its episode (``None``: off)."""


@dataclass(frozen=True, kw_only=True)
class WarmupThenStopOptions(EveryKOptions):
    stop_after: int = option(ge=0)
    """Env steps (all envs together) after which the teacher is no longer asked."""


def _factory(cls: type, name: str, options: type) -> Any:
    def make(num_envs: int, options: Any) -> Any:
        return cls(num_envs, **asdict(options))

    make.__name__ = make.__qualname__ = name
    make.__doc__ = f"Build :class:`{cls.__name__}` from ``feedback.schedule`` (:class:`{options.__name__}`)."
    return declare_options(options, "feedback.schedule", SCHEDULE)(make)


every_k = _factory(EveryK, "every_k", EveryKOptions)
budget = _factory(Budget, "budget", BudgetOptions)
phase_change = _factory(PhaseChange, "phase_change", PhaseChangeOptions)
uncertainty = _factory(Uncertainty, "uncertainty", UncertaintyOptions)
warmup_then_stop = _factory(WarmupThenStop, "warmup_then_stop", WarmupThenStopOptions)

BUILTIN = {
    "every_k": every_k,
    "budget": budget,
    "phase_change": phase_change,
    "uncertainty": uncertainty,
    "warmup_then_stop": warmup_then_stop,
}
