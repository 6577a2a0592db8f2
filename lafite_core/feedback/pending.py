"""Questions in flight: ``feedback.asynchronous`` asks the teacher without waiting for it.

The feedback loop hands each step's questions to :class:`PendingQueries` and steps on. A source
with a ``submit(queries) -> concurrent.futures.Future`` method (the LLM teachers: their requests
go out on their own event loop, so the questions of many steps are in flight together) gets them
that way; any other source is called in one background thread, one batch after another. The loop
collects whatever has been answered at each step (:meth:`PendingQueries.ready`) and everything
before PPO's update (:meth:`PendingQueries.drain`), so a verdict always reaches the rollout it
judged.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from lafite_core.feedback.jsonl import FeedbackLog
from lafite_core.feedback.reference import ReferenceRule
from lafite_core.feedback.sources import FeedbackSource, StopTraining
from lafite_core.feedback.track import EnvTrack
from lafite_core.values import Query, SceneState, Transition, Verdict

log = logging.getLogger("lafite.feedback")


@dataclass
class Batch:
    """One step's questions, sent and not yet applied."""

    step: int
    envs: list[int]
    episodes: list[int]
    """Per question, the env's episode number when it was asked (a verdict that arrives after the
    episode ended is still credited, but no longer moves that env's reference state)."""
    transitions: list[Transition]
    queries: list[Query]
    reasons: list[str] | None
    future: Future
    sent: float
    """``time.perf_counter()`` when the batch was sent."""


def verdicts_or_errors(
    source: FeedbackSource, n: int, get: Callable[[], Sequence[Verdict | None]]
) -> Sequence[Verdict | None]:
    """``get()``'s verdicts for ``n`` questions; a teacher that fails (raises, or answers a
    different number) gives each question a 0 with its error: it never stops training. A
    person's :class:`StopTraining` goes through."""
    try:
        verdicts = get()
        if len(verdicts) != n:
            raise RuntimeError(f"{source.name} returned {len(verdicts)} verdicts for {n} queries")
        return verdicts
    except StopTraining:
        raise
    except Exception as exc:
        log.warning("teacher %s failed: %s", source.name, exc)
        err = f"{type(exc).__name__}: {exc}"
        return [Verdict(0, source=source.name, error=err) for _ in range(n)]


class PendingQueries:
    """The batches in flight, oldest first."""

    def __init__(self, source: FeedbackSource) -> None:
        self.source = source
        self.batches: list[Batch] = []
        self._pool: ThreadPoolExecutor | None = None

    def submit(self, queries: list[Query]) -> Future:
        """Send ``queries`` to the teacher; the future's result is its list of verdicts."""
        submit = getattr(self.source, "submit", None)
        if callable(submit):
            return submit(queries)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="lafite-teacher")
        return self._pool.submit(self.source.judge, queries)

    def add(self, batch: Batch) -> None:
        self.batches.append(batch)

    def ready(self) -> list[Batch]:
        """The batches answered so far, in the order they were sent (a later one waits for an earlier one)."""
        done = []
        while self.batches and self.batches[0].future.done():
            done.append(self.batches.pop(0))
        return done

    def drain(self) -> list[Batch]:
        """Every batch, waiting for the teacher where it has not answered yet."""
        done, self.batches = self.batches, []
        for b in done:
            try:
                b.future.result()
            except Exception:  # read again by verdicts(): the error becomes each verdict's
                pass
        return done

    def verdicts(self, batch: Batch) -> Sequence[Verdict | None]:
        """The batch's verdicts (see :func:`verdicts_or_errors`)."""
        return verdicts_or_errors(self.source, len(batch.queries), batch.future.result)

    def in_flight(self, num_envs: int) -> np.ndarray:
        """Per env, whether a question about it is unanswered."""
        mask = np.zeros(num_envs, dtype=bool)
        for b in self.batches:
            mask[b.envs] = True
        return mask

    def close(self) -> None:
        """Stop the background thread (batches still in flight are dropped)."""
        for b in self.batches:
            b.future.cancel()
        self.batches = []
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


class AsynchronousAsking:
    """:class:`~lafite_core.feedback.loop.FeedbackLoop`'s asking without waiting (its attributes below)."""

    pending: PendingQueries | None
    envs: list[EnvTrack]
    num_envs: int
    credits: list[tuple[int, int, int, float]]
    reference_rule: ReferenceRule
    log: FeedbackLog | None

    # the loop's own, which it defines
    def weight_at(self, step: int) -> float:
        raise NotImplementedError

    def _query(self, env: int, step: int, tr: Transition) -> Query:
        raise NotImplementedError

    def _take(self, q: Query, v: Verdict, latency: float, reasons: list[str] | None) -> dict[str, Any]:
        raise NotImplementedError

    def _send(self, step: int, idx: list[int], scenes: list[SceneState], reasons: list[str] | None) -> None:
        """``feedback.asynchronous``: send the questions about envs ``idx`` and step on."""
        assert self.pending is not None
        transitions = [self.envs[i].transition(scenes[i]) for i in idx]
        queries = [self._query(i, step, tr) for i, tr in zip(idx, transitions)]
        for i in idx:
            self.envs[i].advice = None
        episodes = [self.envs[i].episode for i in idx]
        future = self.pending.submit(queries)
        self.pending.add(Batch(step, idx, episodes, transitions, queries, reasons, future, time.perf_counter()))

    def _collect(self, batches: list[Batch]) -> np.ndarray:
        """Apply answered batches: log and count each verdict, credit ``w * score`` to the step it
        judged (:meth:`pop_credits`), move the reference state if the episode is the one asked
        about. Returns each env's credited feedback."""
        arrived = np.zeros(self.num_envs, dtype=np.float32)
        assert self.pending is not None
        for b in batches:
            latency = (time.perf_counter() - b.sent) / len(b.queries)
            records, weight = [], self.weight_at(b.step)
            for i, episode, tr, q, v in zip(b.envs, b.episodes, b.transitions, b.queries, self.pending.verdicts(b)):
                if v is None:
                    continue
                same = episode == self.envs[i].episode
                advice = self.envs[i].advice
                records.append(self._take(q, v, latency, b.reasons))
                if not same:  # the episode ended while the teacher thought: its advice is stale
                    self.envs[i].advice = advice
                elif v.answered and self.reference_rule.moves(v.score):
                    self.envs[i].rebase(tr.after)
                if v.score:
                    self.credits.append((i, b.step, b.step, weight * v.score))
                    arrived[i] += weight * v.score
            if self.log is not None:
                self.log.write(records)
        return arrived
