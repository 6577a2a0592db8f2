"""Ask the teacher a few questions and let a model answer the rest (``feedback.model``).

``feedback.schedule`` still says when a query exists (every_k k = 4: one per env every 4 steps,
~50,000 in a 200k-step Lift run). With ``feedback.model`` set, :class:`ModelAsker` decides which
of the queries that exist now go to the teacher: ``budget`` of them over the run, paced by
``profile`` (as the ``budget`` schedule paces its queries), spent where the model is least sure
(``choose``). The model (:mod:`lafite_core.feedback.model`), trained online on the teacher's
answers, gives the verdict of every other query: its class of highest probability when that
probability reaches ``confidence`` and every member of the ensemble agrees (``agree``), else
neutral. Its verdicts move the reference state as a teacher's would.

What counts:

* **budget**: questions the teacher was asked and returned a verdict for (a failed query spends
  its question too; a query the teacher declines, e.g. a person shown one env per step, does not).
* **answers**: the verdicts the model trains on: failed queries and a person's timeouts are not
  answers. Before each answer trains it, the model's prediction of it is scored (prequential
  accuracy, in ``metrics.csv``).
* Until ``warmup`` answers the questions are chosen at random and the model's verdict is
  neutral; it retrains each time the answers grew by ``retrain_every`` (or by ``retrain_growth``
  of them, when more), counted in answers, never in time, so a seed gives one run.

``init_from`` starts the model from the answers recorded in other runs' ``feedback.jsonl``
(a person's earlier session serves later ablations); they do not spend this run's budget.

With ``feedback.advice`` on, the model learns the teacher's advice too (:class:`AdviceLearner`: one
model of the same kind per action axis, each answer's sign on that axis its class) and gives it
with its own verdicts, per axis where it is as sure as a verdict must be (0 elsewhere), so the
queries the teacher never sees carry advice as well. An answer without advice (the teacher gave
none: a solved task, a door's opening) teaches 0 on every axis; ``init_from`` records that carry
``advice`` teach it before the run starts.
"""

from __future__ import annotations

import logging
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lafite_core.feedback.advice import AXES
from lafite_core.feedback.advice_model import AdviceLearner, retrain_due, sure_classes
from lafite_core.feedback.ask_options import AskOptions, split_model
from lafite_core.feedback.jsonl import read_jsonl
from lafite_core.feedback.model import CLASSES, FeedbackModel, check_features, features_of
from lafite_core.values import SceneState, Transition, Verdict

if TYPE_CHECKING:
    from lafite_core.envs.tasks import TaskSpec

log = logging.getLogger("lafite.model")


@dataclass
class ModelStats:
    """The model's counters since the last ``metrics.csv`` row."""

    verdicts: list[int] = field(default_factory=lambda: [0, 0, 0])
    """Its verdicts on the queries it answered: bad, neutral, good."""
    train_s: float = 0.0
    """Seconds spent fitting."""
    predict_s: float = 0.0
    """Seconds spent computing features and predicting."""


class ModelAsker:
    """Chooses the teacher's questions among the scheduled queries and answers the others."""

    def __init__(self, task: TaskSpec, model: FeedbackModel, options: AskOptions, seed: int = 0) -> None:
        self.task, self.model, self.options = task, model, options
        self.features_of = features_of(task)
        self.rng = np.random.default_rng(int(seed) + 7_919)
        self.x: list[list[float]] = []
        self.y: list[int] = []
        self.phases: dict[str, int] = {}
        """Answers per task phase (of the reference state)."""
        self.spent = 0
        """Questions asked of the teacher so far (the budget used)."""
        self.fitted_at = 0
        """Answers at the last fit (0: never fitted)."""
        self.recent: deque[bool] = deque(maxlen=options.window)
        """Whether the model predicted each recent answer (before training on it)."""
        self.stats = ModelStats()
        self.started = False
        self.n_reused = 0
        self.advice: AdviceLearner | None = None
        """Learns the teacher's advice (``feedback.advice`` on; set by :func:`make_asker`)."""
        self.reused_advice: list[tuple[list[float], list[int]]] = []
        """The ``init_from`` answers that carry advice (features, advice), for :attr:`advice`."""
        for path in options.init_from:
            self._reuse(path)
        if self.x:
            self._fit()

    # -- features and predictions -----------------------------------------------------------------
    def features(self, transitions: list[Transition]) -> np.ndarray:
        t0 = time.perf_counter()
        x = np.asarray([self.features_of(self.task, tr) for tr in transitions], dtype=np.float32)
        self.stats.predict_s += time.perf_counter() - t0
        return x

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row: the model's verdict (-1, 0, +1) and how unsure it is (higher: ask the teacher)."""
        t0 = time.perf_counter()
        scores, unsure = self._predict(x)
        if len(self.y) < self.options.warmup or not self.fitted_at:
            scores = np.zeros(len(x), dtype=np.int64)  # it has not learned enough to answer
        self.stats.predict_s += time.perf_counter() - t0
        return scores, unsure

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        probs = self.model.predict(x)
        scores, conf = sure_classes(probs, self.options)
        if self.options.choose == "disagreement" and probs.shape[0] > 1:
            return scores, probs.var(axis=0).sum(axis=1)
        return scores, 1.0 - conf

    # -- choosing the teacher's questions ------------------------------------------------------------
    def target(self, f: float) -> float:
        f = min(max(f, 0.0), 1.0)
        shape = {"constant": f, "decreasing": 1 - (1 - f) ** 2, "increasing": f * f}[self.options.profile]
        return self.options.budget * shape

    def choose(self, progress: float, unsure: np.ndarray, phases: list[str] | None = None) -> list[int]:
        """Positions of the candidates the teacher is asked now, the most unsure first (with
        ``balance: phase``, those of the phase with the fewest answers before all others)."""
        allowance = min(int(self.target(progress)) - self.spent, self.options.budget - self.spent, len(unsure))
        if allowance <= 0:
            return []
        share = self.options.random_share  # drawn only when set: runs without it draw as before
        at_random = self.options.choose == "random" or len(self.y) < self.options.warmup
        if at_random or (share and self.rng.random() < share):
            return sorted(int(i) for i in self.rng.choice(len(unsure), size=allowance, replace=False))
        order = np.argsort(-unsure, kind="stable")
        if self.options.balance == "phase" and phases is not None:
            order = np.asarray(sorted(order, key=lambda i: self.phases.get(phases[i], 0)), dtype=np.int64)
        return [int(i) for i in order[:allowance]]

    # -- answers -----------------------------------------------------------------------------------------
    def asked(self, x: np.ndarray, verdict: Verdict, phase: str = "") -> None:
        """The teacher returned ``verdict`` for a question with features ``x`` (in task phase
        ``phase``): spend it, learn from it."""
        self.spent += 1
        if not verdict.answered:
            return
        self.phases[phase] = self.phases.get(phase, 0) + 1
        predicted = int(self._predict(x[None])[0][0]) if self.fitted_at else 0
        self.recent.append(predicted == verdict.score)
        self.x.append([float(v) for v in x])
        self.y.append(CLASSES.index(verdict.score))
        if self.advice is not None:  # no advice (a solved task, a door's opening): that, learned as 0s
            self.advice.add(x, verdict.advice or (0,) * len(AXES))

    def answered(self, scores: list[int], by_teacher: set[int], x: np.ndarray | None = None) -> dict[int, Any]:
        """The model answered the positions of ``scores`` not in ``by_teacher`` (counted in
        ``metrics.csv``); with ``x`` (their features) and an :class:`AdviceLearner`, its advice for
        each of them (position -> advice or ``None``)."""
        rest = [j for j in range(len(scores)) if j not in by_teacher]
        for j in rest:
            self.stats.verdicts[CLASSES.index(scores[j])] += 1
        if x is None or self.advice is None or not rest:
            return {}
        t0 = time.perf_counter()
        given = self.advice.predict(x[rest], len(self.y) >= self.options.warmup)
        self.stats.predict_s += time.perf_counter() - t0
        return dict(zip(rest, given, strict=True))

    def end_round(self) -> None:
        """Retrain when the answers grew enough since the last fit."""
        n = len(self.y)
        if retrain_due(n, self.fitted_at, self.options):
            self._fit()
        if self.advice is not None and self.advice.grown():
            t0 = time.perf_counter()
            self.advice.fit()
            self.stats.train_s += time.perf_counter() - t0
        if not self.started and n >= self.options.warmup and self.fitted_at:
            self.started = True
            acc = f"{np.mean(self.recent):.0%}" if self.recent else "-"
            msg = f"feedback model {self.model.name}: answering from now on ({n} answers; prequential accuracy {acc})"
            log.info(msg)

    def _fit(self) -> None:
        t0 = time.perf_counter()
        self.model.fit(np.asarray(self.x, dtype=np.float32), np.asarray(self.y, dtype=np.int64))
        self.fitted_at = len(self.y)
        self.stats.train_s += time.perf_counter() - t0

    def _reuse(self, path: str) -> None:
        p = Path(path).expanduser()
        if p.is_dir():
            p = p / "feedback.jsonl"
        if not p.is_file():
            raise ValueError(
                f"feedback.model.init_from: {str(p)!r} not found; give a feedback.jsonl or its run directory"
            )
        for row in read_jsonl(p):
            info = row.get("info") or {}
            if row.get("error") is not None or info.get("timeout") or row.get("score") not in CLASSES:
                continue  # not an answer
            tr = Transition(SceneState.from_dict(row["before"]), SceneState.from_dict(row["after"]))
            try:
                x = self.features_of(self.task, tr)
            except KeyError as exc:
                raise ValueError(
                    f"feedback.model.init_from: {p} records another task's scenes ({exc.args[0]}); "
                    f"give runs of task {self.task.name!r}"
                ) from None
            self.x.append([float(v) for v in x])
            self.y.append(CLASSES.index(int(row["score"])))
            if row.get("advice") is not None:
                self.reused_advice.append((self.x[-1], [int(v) for v in row["advice"]]))
            phase = str(row.get("phase", ""))
            self.phases[phase] = self.phases.get(phase, 0) + 1
            self.n_reused += 1

    # -- records and resume ----------------------------------------------------------------------------
    def metrics(self) -> dict[str, Any]:
        """This row's ``model_*`` columns (then the counters start again)."""
        stats, self.stats = self.stats, ModelStats()
        total = sum(stats.verdicts)
        share = [round(v / total, 4) if total else "" for v in stats.verdicts]
        return {
            "model_answers": len(self.y),
            "model_questions": self.spent,
            "model_verdicts": total,
            "model_good": share[2],
            "model_bad": share[0],
            "model_neutral": share[1],
            "model_accuracy": round(float(np.mean(self.recent)), 4) if self.recent else "",
            "model_train_s": round(stats.train_s, 4),
            "model_predict_s": round(stats.predict_s, 4),
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            "x": np.asarray(self.x, dtype=np.float32),
            "y": np.asarray(self.y, dtype=np.int64),
            "spent": self.spent,
            "phases": dict(self.phases),
            "fitted_at": self.fitted_at,
            "recent": list(self.recent),
            "started": self.started,
            "rng": self.rng.bit_generator.state,
            "model": self.model.state_dict(),
            "advice": self.advice.state_dict() if self.advice is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        try:
            self.x = [[float(v) for v in row] for row in state["x"]]
            self.y = [int(v) for v in state["y"]]
            if len(self.x) != len(self.y):
                raise ValueError(f"{len(self.x)} feature rows for {len(self.y)} answers")
            self.spent, self.fitted_at = int(state["spent"]), int(state["fitted_at"])
            self.phases = {str(k): int(v) for k, v in state.get("phases", {}).items()}  # older runs: none
            self.recent = deque((bool(v) for v in state["recent"]), maxlen=self.options.window)
            self.started = bool(state["started"])
            self.rng.bit_generator.state = state["rng"]
            self.model.load_state_dict(state["model"])
            if self.advice is not None and state.get("advice"):  # older runs: none
                self.advice.load_state_dict(state["advice"])
        except Exception as exc:
            raise ValueError(
                f"resume.pt: the feedback model's state does not load ({type(exc).__name__}: {exc}); "
                "the run's other files are untouched: resume with the config it was trained with, "
                "or start a new run"
            ) from None


def make_asker(
    task: TaskSpec, spec: dict[str, Any], models: dict[str, Any], seed: int, advice: bool = False
) -> ModelAsker | None:
    """The :class:`ModelAsker` ``feedback.model`` asks for (``None`` when it is empty: no model);
    ``advice``: the run uses advice, so the model learns it too (:class:`AdviceLearner`)."""
    if not spec:
        return None
    ask, own = split_model(spec)
    if ask.name not in models:
        raise ValueError(f"feedback.model.name: unknown feedback model {ask.name!r}; valid models are {sorted(models)}")
    check_features(task)
    model = models[ask.name](task, own, seed)
    asker = ModelAsker(task, model, ask, seed)
    if advice:
        asker.advice = AdviceLearner([models[ask.name](task, own, seed + 1 + a) for a in range(len(AXES))], ask)
        for x, given in asker.reused_advice:  # init_from: recorded advice, learned before the run
            asker.advice.add(np.asarray(x, dtype=np.float32), given)
        if asker.reused_advice:
            asker.advice.fit()
    return asker


def say_model(asker: ModelAsker, expected: int | None, file: Any = None) -> None:
    """Before training: how many of the scheduled queries the teacher gets and the model answers."""
    o = asker.options
    reused = f"; it starts from {asker.n_reused} recorded answers" if asker.n_reused else ""
    of = f" of about {expected:,} scheduled" if expected else ""
    if asker.fitted_at and len(asker.y) >= o.warmup:
        until = ""  # recorded answers: it answers from the first query
    elif o.warmup:
        until = f"; until it has {o.warmup} answers the questions are chosen at random and the model says neutral"
    else:
        until = "; until its first fit the model says neutral"
    print(
        f"lafite: feedback model {o.name}: the teacher is asked {o.budget:,} questions{of} ({o.profile}, "
        f"chosen by {o.choose}); the model answers the others{reused}{until}",
        file=file or sys.stderr,
    )
