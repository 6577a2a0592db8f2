"""The reward-combination loop: ask the teacher on schedule, turn verdicts into reward.

Read top to bottom: :func:`combine_rewards` is the whole reward rule; :class:`FeedbackLoop`
decides, per step, which envs are queried (scheduler), what each query compares against (the
*reference state*, :mod:`lafite_core.feedback.reference`), asks the teacher, logs every answer and
returns the rewards. :meth:`FeedbackLoop.process` is one step, in its jobs' order: keep each env's
actions and frames, select the envs to ask, ask them, place the credit, end episodes.

Beyond the paper's ``r_env + w * score``: ``feedback.weight_schedule`` anneals ``w`` (e.g. to 0
by the end of training, :class:`WeightSchedule`), and ``feedback.credit: spread`` divides a
verdict over the steps since the env's previous query instead of crediting the queried step
(:meth:`FeedbackLoop.pop_credits`; the training loop adds them to the rollout before PPO's
returns are computed).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.advice import ADVICE_MODES, advice_terms
from lafite_core.feedback.asking import ModelAsker
from lafite_core.feedback.jsonl import FeedbackLog, read_jsonl
from lafite_core.feedback.pending import AsynchronousAsking, PendingQueries, verdicts_or_errors
from lafite_core.feedback.reference import REFERENCES, ReferenceRule, reference_rule
from lafite_core.feedback.schedulers import ScheduleContext, Scheduler
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.feedback.stats import FeedbackStats, TeacherUsage
from lafite_core.feedback.track import MAX_ACTIONS_KEPT, MAX_FRAMES_KEPT, EnvTrack, anchor_features, probe_query
from lafite_core.feedback.weights import CREDITS, WeightSchedule, combine_rewards
from lafite_core.values import Query, SceneState, Transition, Verdict

__all__ = [
    "CREDITS",
    "MAX_ACTIONS_KEPT",
    "MAX_FRAMES_KEPT",
    "REFERENCES",
    "EnvTrack",
    "FeedbackLog",
    "FeedbackLoop",
    "FeedbackStats",
    "TeacherUsage",
    "WeightSchedule",
    "combine_rewards",
    "probe_query",
    "read_jsonl",
]

log = logging.getLogger("lafite.feedback")


class FeedbackLoop(AsynchronousAsking):
    """Schedules queries, keeps each env's reference state, asks the teacher, shapes rewards.

    Build it from a config with :meth:`from_config`, or with keyword arguments:

    Args:
        task: the task being trained.
        source: the teacher, or ``None`` for the sparse baseline (no queries at all).
        scheduler: decides which envs are asked at each step.
        describe: ``describe(task, transition) -> str`` (the ``describe_scene`` hook).
        num_envs: number of envs.
        weight: ``w`` in ``r = r_env + w * score``.
        reference: ``"since_last_verdict"`` or ``"since_last_query"``
            (:mod:`lafite_core.feedback.reference`), or a :class:`ReferenceRule`.
        log: where each query is recorded (``feedback.jsonl``), or ``None``.
        weight_schedule: how ``weight`` changes over the run (needs ``total_steps``).
        credit: ``queried_step`` (the paper) or ``spread``.
        total_steps: planned vector-env steps of the run (schedulers and weight schedule use it).
        model: a feedback model that chooses which scheduled queries the teacher gets and answers
            the others (``feedback.model``, :mod:`lafite_core.feedback.asking`), or ``None``.
        asynchronous: ask without waiting (``feedback.asynchronous``, :mod:`lafite_core.feedback.pending`):
            each verdict is credited to the step it judged through :meth:`pop_credits`.
    """

    def __init__(
        self,
        task: TaskSpec,
        *,
        source: FeedbackSource | None,
        scheduler: Scheduler | None,
        describe: Callable[[TaskSpec, Transition], str],
        num_envs: int,
        weight: float = 1.0,
        reference: str | ReferenceRule = "since_last_verdict",
        log: FeedbackLog | None = None,
        weight_schedule: WeightSchedule | None = None,
        credit: str = "queried_step",
        total_steps: int = 0,
        model: ModelAsker | None = None,
        advice: str = "off",
        advice_weight: float = 0.1,
        asynchronous: bool = False,
    ) -> None:
        self.reference_rule = reference if isinstance(reference, ReferenceRule) else reference_rule(reference)
        if credit not in CREDITS:
            raise ValueError(f"feedback.credit must be one of {list(CREDITS)}; received {credit!r}")
        self.task, self.source, self.scheduler, self.describe, self.log = task, source, scheduler, describe, log
        self.num_envs = num_envs
        if advice not in ADVICE_MODES:
            raise ValueError(f"feedback.advice must be one of {list(ADVICE_MODES)}; received {advice!r}")
        self.advice, self.advice_weight = advice, float(advice_weight)
        self.last_advice = np.zeros(num_envs, dtype=np.float32)
        """Per env, the advice term of the last step's reward (``feedback.advice: reward``)."""
        self.last_advice_dirs = np.zeros((num_envs, 4), dtype=np.float32)
        """Per env, the advice the last step's action followed (zeros: none; ``feedback.advice`` on)."""
        self.weight = float(weight)
        self.weight_schedule = weight_schedule or WeightSchedule()
        self.credit = credit
        self.total_steps = total_steps
        self.model = model if source is not None else None
        self.envs = [EnvTrack() for _ in range(num_envs)]
        """One :class:`EnvTrack` per env."""
        self.last_feedback = np.zeros(num_envs, dtype=np.float32)
        """Per env, ``w * score`` of the last step (0 where nothing was asked)."""
        self.last_scores = np.zeros(num_envs, dtype=np.float32)
        """Per env, the verdict of the last step (-1, 0, +1; 0 where nothing was asked)."""
        self.last_queried: list[int] = []
        """The envs queried at the last step (by the teacher or the feedback model)."""
        self.credits: list[tuple[int, int, int, float]] = []
        self.errors_total = 0
        """Failed queries over the whole run (with :attr:`first_error`, in ``eval.json``)."""
        self.first_error: str | None = None
        self.stats = FeedbackStats()
        if asynchronous and (credit == "spread" or model is not None):
            raise ValueError("feedback.asynchronous works with credit: queried_step and no feedback.model")
        self.pending = PendingQueries(source) if asynchronous and source is not None else None
        """With ``feedback.asynchronous``: the questions in flight."""
        self._late = np.zeros(num_envs, dtype=np.float32)
        self.anchor_obs: np.ndarray | None = None
        """Set it (to zeros) and each step refills it and :attr:`final_anchor_obs` (:func:`anchor_features`)."""
        self.final_anchor_obs: np.ndarray | None = None

    @classmethod
    def from_config(
        cls,
        cfg: Any,
        task: TaskSpec,
        source: FeedbackSource | None,
        scheduler: Scheduler | None,
        describe: Callable[[TaskSpec, Transition], str],
        log: FeedbackLog | None = None,
        model: ModelAsker | None = None,
    ) -> FeedbackLoop:
        """The loop a :class:`~lafite_core.config.Config` asks for (``feedback.*``, ``env.num_envs``)."""
        fb = cfg.feedback
        return cls(
            task,
            source=source,
            scheduler=scheduler,
            describe=describe,
            num_envs=cfg.env.num_envs,
            weight=fb.weight,
            reference=fb.reference,
            log=log,
            weight_schedule=WeightSchedule.from_dict(fb.weight_schedule),
            credit=fb.credit,
            model=model,
            advice=fb.advice,
            advice_weight=fb.advice_weight,
            asynchronous=fb.asynchronous,
        )

    def start(self, scenes: list[SceneState], frames: Sequence[Any] | None = None, step: int = 0) -> None:
        """Set every env's reference state to its first scene (and its first frame, when rendering);
        ``step``: the vector step the run (re)starts at (a resumed run's)."""
        for i, track in enumerate(self.envs):
            track.restart(scenes[i], None if frames is None else frames[i])
            track.last_query_step = step - 1
        self.credits = []

    def weight_at(self, step: int) -> float:
        """``w`` at vector step ``step`` (``feedback.weight`` times the weight schedule)."""
        f = step / self.total_steps if self.total_steps > 0 else 0.0
        return self.weight * self.weight_schedule.factor(f)

    def process(
        self,
        step: int,
        actions: np.ndarray,
        env_rewards: np.ndarray,
        scenes: list[SceneState],
        done: np.ndarray,
        reset_scenes: list[SceneState | None],
        crashed: np.ndarray | None = None,
        policy: dict[str, np.ndarray] | None = None,
        *,
        frames: Sequence[Any] | None = None,
        reset_frames: Sequence[Any] | None = None,
    ) -> np.ndarray:
        """Run one step of the loop and return the rewards the agent trains on.

        Envs in ``crashed`` (their worker died this step) are not asked about: their final
        scene is the last one seen before the crash. ``frames`` / ``reset_frames`` (when the
        envs render) are each env's frame after the step and, for an env that ended, the first
        frame of its next episode.
        """
        advised = self._advice_reward(actions)  # this step's action against the advice it followed
        for i, track in enumerate(self.envs):
            track.push(actions[i], None if frames is None else frames[i])
        scores = np.zeros(self.num_envs, dtype=np.float32)
        arrived = self._collect(self.pending.ready()) if self.pending is not None else None
        idx, reasons = self._select(step, scenes, done, crashed, policy)
        if idx and self.pending is not None:
            self._send(step, idx, scenes, reasons)
        elif idx:
            scores[idx] = self._ask(step, idx, scenes, reasons)
        self.last_queried, self.last_scores = idx, scores
        weight = self.weight_at(step)
        self.last_feedback = np.float32(weight) * scores
        if arrived is not None:  # verdicts on earlier steps, credited there: counted in this step's feedback
            self.last_feedback += arrived + self._late
            self._late[:] = 0
        shaped = self._place_credit(step, scores)
        for i in idx:
            self.envs[i].last_query_step = step  # a neutral verdict is a query too
        self._end_step(step, scenes, done, reset_scenes, reset_frames)
        rewards = combine_rewards(env_rewards, shaped, weight)
        return rewards if advised is None else rewards + advised.astype(rewards.dtype)

    def _advice_reward(self, actions: np.ndarray) -> np.ndarray | None:
        """``feedback.advice: reward``: the reward term (:func:`advice_terms`); ``None`` when there is none."""
        if self.advice == "off":
            return None
        reward, self.last_advice_dirs = advice_terms(self.envs, actions, self.advice, self.advice_weight)
        if reward is not None:
            self.last_advice = reward
        return reward

    def _select(
        self,
        step: int,
        scenes: list[SceneState],
        done: np.ndarray,
        crashed: np.ndarray | None,
        policy: dict[str, np.ndarray] | None,
    ) -> tuple[list[int], list[str] | None]:
        """The envs the scheduler asks about this step (never a crashed one), and its reasons."""
        if self.source is None or self.scheduler is None:
            return [], None
        can = np.ones(self.num_envs, dtype=bool) if crashed is None else ~np.asarray(crashed, dtype=bool)
        if self.pending is not None:  # an env whose last question is unanswered is not asked again yet
            can &= ~self.pending.in_flight(self.num_envs)
        ctx = ScheduleContext(
            step=step,
            episode_steps=np.array([t.episode_steps for t in self.envs], dtype=np.int64),
            scenes=scenes,
            done=done,
            phases=[self.task.phase(sc) for sc in scenes],
            total_steps=self.total_steps,
            policy=dict(policy or {}),
            available=can,
        )
        decision = self.scheduler.select(ctx)
        reasons: list[str] | None = None
        if isinstance(decision, tuple):
            decision, reasons = decision
        ask = np.asarray(decision, dtype=bool)
        if ask.shape != (self.num_envs,):
            raise RuntimeError(f"scheduler returned shape {ask.shape}; expected ({self.num_envs},)")
        return [int(i) for i in np.flatnonzero(ask & can)], reasons

    def _place_credit(self, step: int, scores: np.ndarray) -> np.ndarray:
        """The scores credited at this step: all of them (``queried_step``), or none with the
        weighted scores kept for :meth:`pop_credits` (``spread``)."""
        if self.credit != "spread":
            return scores
        for i in np.flatnonzero(scores):
            track = self.envs[int(i)]
            first = max(track.last_query_step + 1, step - track.episode_steps + 1)
            self.credits.append((int(i), first, step, float(self.last_feedback[i])))
        return np.zeros_like(scores)

    def _end_step(
        self,
        step: int,
        scenes: list[SceneState],
        done: np.ndarray,
        reset_scenes: list[SceneState | None],
        reset_frames: Sequence[Any] | None,
    ) -> None:
        """Remember this step's scenes; an env whose episode ended starts its next one."""
        for i, track in enumerate(self.envs):
            track.previous = scenes[i]
        if self.anchor_obs is not None:
            self.anchor_obs, self.final_anchor_obs = anchor_features(self.envs, self.task, scenes, step, done)
        for i in np.flatnonzero(done):
            track = self.envs[int(i)]
            track.restart(reset_scenes[int(i)], reset_frames[int(i)] if reset_frames is not None else None)
            track.last_query_step = step

    def pop_credits(self) -> list[tuple[int, int, int, float]]:
        """Spread verdicts since the last call: ``(env, first_step, last_step, total)`` each.

        ``total`` (weighted score) is meant to be divided evenly over vector steps
        ``first_step .. last_step`` of env ``env`` (the steps since its previous query).
        """
        if self.pending is not None:
            self._late += self._collect(self.pending.drain())
        credits, self.credits = self.credits, []
        return credits

    def _ask(self, step: int, idx: list[int], scenes: list[SceneState], reasons: list[str] | None) -> list[int]:
        """Ask about envs ``idx`` (the teacher, or for the queries it is not asked the feedback
        model), move their reference states by the rule, log the teacher's answers."""
        transitions = [self.envs[i].transition(scenes[i]) for i in idx]
        for i in idx:
            self.envs[i].advice = None  # a new query: only its own answer's advice counts
        out = [0] * len(idx)
        if self.model is None:
            chosen, x = list(range(len(idx))), None
        else:
            x = self.model.features(transitions)
            predicted, unsure = self.model.predict(x)
            out = [int(s) for s in predicted]
            balance = self.model.options.balance != "none"
            phases = [self.task.phase(tr.before) for tr in transitions] if balance else None
            chosen = self.model.choose((step + 1) / self.total_steps if self.total_steps else 0.0, unsure, phases)
        queries = [self._query(idx[j], step, transitions[j]) for j in chosen]
        t0 = time.perf_counter()
        verdicts = self._judge(queries) if queries else []
        latency = (time.perf_counter() - t0) / len(queries) if queries else 0.0
        records, by_teacher, failed = [], set(), set()
        for j, q, v in zip(chosen, queries, verdicts):
            if v is None:  # not asked (e.g. a person is shown one env per step): the model's verdict stays
                continue
            by_teacher.add(j)
            if not v.answered:  # a failure's 0 pays nothing and moves no reference state
                failed.add(j)
            out[j] = v.score
            records.append(self._take(q, v, latency, reasons))
            if self.model is not None and x is not None:
                self.model.asked(x[j], v, q.phase)
        if self.model is not None:  # its verdicts counted, and its advice where it answered (advice on)
            for j, given in self.model.answered(out, by_teacher, x if self.advice != "off" else None).items():
                self.envs[idx[j]].advice = given
        for j, i in enumerate(idx):
            if (j in by_teacher or self.model is not None) and j not in failed and self.reference_rule.moves(out[j]):
                self.envs[i].rebase(transitions[j].after)
        if self.log is not None:
            self.log.write(records)
        if self.model is not None:
            self.model.end_round()
        return out

    def _take(self, q: Query, v: Verdict, latency: float, reasons: list[str] | None) -> dict[str, Any]:
        """The teacher's answer to ``q``: counted, its advice kept; its ``feedback.jsonl`` line."""
        self._count(v, latency)
        self.envs[q.env_index].advice = v.advice
        return self._record(q, v, latency, reasons)

    def _query(self, env: int, step: int, tr: Transition) -> Query:
        return Query(env, step, self.task.name, tr, self.describe(self.task, tr), self.task.phase(tr.before))

    def _judge(self, queries: list[Query]) -> Sequence[Verdict | None]:
        """The teacher's verdicts; a teacher that fails gives each query a 0 with its error."""
        assert self.source is not None
        return verdicts_or_errors(self.source, len(queries), lambda: self.source.judge(queries))  # type: ignore[union-attr]

    def _record(self, q: Query, v: Verdict, latency: float, reasons: list[str] | None) -> dict[str, Any]:
        """One ``feedback.jsonl`` line."""
        return {
            "step": q.step,
            "env": q.env_index,
            "episode_step": q.transition.after.step,
            "phase": q.phase,
            "schedule_reason": reasons[q.env_index] if reasons else None,
            "source": v.source or self.source.name,  # type: ignore[union-attr]  # a record is of an asked teacher
            "score": v.score,
            "verdict": v.label,
            "response": v.text,
            "latency_s": round(v.latency_s or latency, 6),
            "error": v.error,
            "info": v.info,
            "scene_text": q.scene_text,
            "before": q.transition.before.to_dict(),
            "after": q.transition.after.to_dict(),
            **({"advice": list(v.advice)} if v.advice is not None else {}),
        }

    def _count(self, v: Verdict, latency: float) -> None:
        if v.error is not None:
            self.errors_total += 1
            self.first_error = self.first_error or v.error
        self.stats.count(v, latency)

    def close(self) -> None:
        """Drop the questions still in flight (``feedback.asynchronous``); the teacher is closed by its owner."""
        if self.pending is not None:
            self.pending.close()

    def pop_stats(self) -> FeedbackStats:
        """The counters since the last call (for one ``metrics.csv`` row)."""
        stats, self.stats = self.stats, FeedbackStats()
        return stats
