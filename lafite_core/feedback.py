"""The reward-combination loop: ask the teacher on schedule, turn verdicts into reward.

Read top to bottom: :func:`combine_rewards` is the whole reward rule; :class:`FeedbackLoop`
decides, per step, which envs are queried (scheduler), what each query compares against
(the *reference state*), asks the teacher, logs every answer and returns the rewards.

The reference state is owned here, not by teachers:

* ``since_last_verdict`` (default): the state at the last non-neutral verdict. The anchor
  moves only when the teacher says +1 or -1, so a slow drift back is judged against the
  same anchor as the fast move that earned the +1, and the feedback over an episode sums to
  roughly net progress. Judging against the previous query instead can be farmed (fast in,
  slow out): DESIGN.md section 6 measured 0/100 vs 96/100 on Lift.
* ``since_last_query``: the paper's s_t -> s_t+k.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from lafite_core.schedulers import ScheduleContext, Scheduler
from lafite_core.sources import FeedbackSource, StopTraining
from lafite_core.tasks import TaskSpec
from lafite_core.values import Query, SceneState, Transition, Verdict

log = logging.getLogger("lafite.feedback")

REFERENCES = ("since_last_verdict", "since_last_query")
MAX_ACTIONS_KEPT = 32


def combine_rewards(env_rewards: np.ndarray, scores: np.ndarray, weight: float) -> np.ndarray:
    """``r = r_env + weight * r_feedback`` (the paper's rule).

    Example:
        >>> combine_rewards(np.array([0.0, 100.0]), np.array([1, -1]), 1.0).tolist()
        [1.0, 99.0]
    """
    return env_rewards.astype(np.float32) + np.float32(weight) * scores.astype(np.float32)


class FeedbackLog:
    """Append-only JSON lines, one object per query, flushed after every batch.

    Opened in append mode: an existing log is never truncated.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = open(self.path, "a", encoding="utf-8")

    def write(self, records: list[dict[str, Any]]) -> None:
        if self._fh is None:
            raise RuntimeError(f"feedback log {self.path} is closed")
        for rec in records:
            self._fh.write(json.dumps(rec, default=str) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_jsonl(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a JSON-lines file; a torn last line (from a crash) is skipped with a warning."""
    rows = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                log.warning("%s: skipped a torn last line %d", path, i + 1)
                continue
            raise ValueError(f"{path}:{i + 1}: not valid JSON: {line[:80]!r}") from None
    return rows


@dataclass
class FeedbackStats:
    """Counters since the last :meth:`FeedbackLoop.pop_stats`."""

    queries: int = 0
    good: int = 0
    bad: int = 0
    neutral: int = 0
    errors: int = 0
    feedback_sum: float = 0.0
    latency_sum: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)


class FeedbackLoop:
    """Schedules queries, keeps each env's reference state, asks the teacher, shapes rewards.

    Args:
        task: the task being trained.
        source: the teacher, or ``None`` for the sparse baseline (no queries at all).
        scheduler: decides which envs are asked at each step.
        weight: ``w`` in ``r = r_env + w * score``.
        reference: ``"since_last_verdict"`` or ``"since_last_query"`` (see module docstring).
        describe: ``describe(task, transition) -> str`` (the ``describe_scene`` hook).
        log: where each query is recorded (``feedback.jsonl``), or ``None``.
        num_envs: number of envs.
    """

    def __init__(
        self,
        task: TaskSpec,
        source: FeedbackSource | None,
        scheduler: Scheduler | None,
        weight: float,
        reference: str,
        describe: Callable[[TaskSpec, Transition], str],
        log: FeedbackLog | None,
        num_envs: int,
    ) -> None:
        if reference not in REFERENCES:
            raise ValueError(f"feedback.reference must be one of {list(REFERENCES)}; received {reference!r}")
        self.task = task
        self.source = source
        self.scheduler = scheduler
        self.weight = float(weight)
        self.reference = reference
        self.describe = describe
        self.log = log
        self.num_envs = num_envs
        self.anchors: list[SceneState | None] = [None] * num_envs
        self.actions: list[list[tuple[float, ...]]] = [[] for _ in range(num_envs)]
        self.episode_steps = np.zeros(num_envs, dtype=np.int64)
        self.stats = FeedbackStats()

    def start(self, scenes: list[SceneState]) -> None:
        """Set every env's reference state to its first scene."""
        self.anchors = list(scenes)
        self.actions = [[] for _ in range(self.num_envs)]
        self.episode_steps[:] = 0

    def process(
        self,
        step: int,
        actions: np.ndarray,
        env_rewards: np.ndarray,
        scenes: list[SceneState],
        done: np.ndarray,
        reset_scenes: list[SceneState | None],
        crashed: np.ndarray | None = None,
    ) -> np.ndarray:
        """Run one step of the loop and return the rewards the agent trains on.

        Envs in ``crashed`` (their worker died this step) are not asked about: their final
        scene is the last one seen before the crash.
        """
        self.episode_steps += 1
        for i in range(self.num_envs):
            acts = self.actions[i]
            acts.append(tuple(round(float(a), 3) for a in actions[i]))
            if len(acts) > MAX_ACTIONS_KEPT:
                del acts[0]
        scores = np.zeros(self.num_envs, dtype=np.float32)
        if self.source is not None and self.scheduler is not None:
            ctx = ScheduleContext(step=step, episode_steps=self.episode_steps.copy(), scenes=scenes, done=done)
            ask = np.asarray(self.scheduler.select(ctx), dtype=bool)
            if crashed is not None:
                ask = ask & ~crashed
            idx = [int(i) for i in np.flatnonzero(ask)]
            if idx:
                scores[idx] = self._ask(step, idx, scenes)
        for i in np.flatnonzero(done):
            self.anchors[int(i)] = reset_scenes[int(i)]
            self.actions[int(i)] = []
            self.episode_steps[int(i)] = 0
        return combine_rewards(env_rewards, scores, self.weight)

    def _ask(self, step: int, idx: list[int], scenes: list[SceneState]) -> list[int]:
        verdicts: Sequence[Verdict | None]
        queries = []
        for i in idx:
            before = self.anchors[i] or scenes[i]
            tr = Transition(before=before, after=scenes[i], actions=tuple(self.actions[i]))
            phase = self.task.phase(before)
            queries.append(Query(i, step, self.task.name, tr, self.describe(self.task, tr), phase))
        t0 = time.perf_counter()
        assert self.source is not None
        try:
            verdicts = self.source.judge(queries)
            if len(verdicts) != len(queries):
                raise RuntimeError(f"{self.source.name} returned {len(verdicts)} verdicts for {len(queries)} queries")
        except StopTraining:
            raise
        except Exception as exc:  # a failing teacher never stops training
            log.warning("teacher %s failed: %s", self.source.name, exc)
            err = f"{type(exc).__name__}: {exc}"
            verdicts = [Verdict(0, source=self.source.name, error=err) for _ in queries]
        elapsed = time.perf_counter() - t0
        records, out = [], []
        for q, v in zip(queries, verdicts):
            if v is None:  # not asked (e.g. a person is shown one env per step)
                out.append(0)
                continue
            self._count(v, elapsed / len(queries))
            if v.score != 0 or self.reference == "since_last_query":
                self.anchors[q.env_index] = q.transition.after
                self.actions[q.env_index] = []
            out.append(v.score)
            records.append(
                {
                    "step": q.step,
                    "env": q.env_index,
                    "episode_step": q.transition.after.step,
                    "phase": q.phase,
                    "source": v.source or self.source.name,
                    "score": v.score,
                    "verdict": v.label,
                    "response": v.text,
                    "latency_s": round(v.latency_s or elapsed / len(queries), 6),
                    "error": v.error,
                    "info": v.info,
                    "scene_text": q.scene_text,
                    "before": q.transition.before.to_dict(),
                    "after": q.transition.after.to_dict(),
                }
            )
        if self.log is not None:
            self.log.write(records)
        return out

    def _count(self, v: Verdict, latency: float) -> None:
        s = self.stats
        s.queries += 1
        s.good += v.score == 1
        s.bad += v.score == -1
        s.neutral += v.score == 0
        s.errors += v.error is not None
        s.feedback_sum += v.score * self.weight
        s.latency_sum += v.latency_s or latency
        for key, value in v.info.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                s.extra[key] = s.extra.get(key, 0.0) + float(value)

    def pop_stats(self) -> FeedbackStats:
        stats, self.stats = self.stats, FeedbackStats()
        return stats
