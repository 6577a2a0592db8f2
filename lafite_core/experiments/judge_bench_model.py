"""``lafite judge-bench --model``: how many answers of a teacher does a feedback model need?

Beside the judge-bench set (the questions every teacher is scored on), a *pool* of other
transitions is collected (other episodes, another seed: :func:`lafite_core.experiments.judge_bench_set.collect`)
and the teacher answers them once. For each ``n`` the model (``feedback.model``'s, e.g. the built-in
``ensemble``) is trained from scratch on the teacher's first ``n`` answers (in a seeded random
order; failed answers and a person's timeouts are not answers) and predicts the set: its accuracy
against the oracle's decisive labels, its balanced accuracy (mean over good and bad moves) and
its accuracy per phase, with the answers of each phase it was trained on. A learning curve per
teacher: where a model stops improving, more answers buy little; an error that a phase keeps
says which answers are missing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lafite_core.envs.tasks import TaskSpec
from lafite_core.experiments.judge_bench_set import collect, row_query
from lafite_core.feedback.model import CLASSES, features_of

ANSWERS = (50, 100, 200, 500, 1000, 2000)
"""Default answer counts of the curve."""
POOL_SEED = 10_000
"""Added to ``--seed`` for the pool's episodes (never the set's)."""


def pool_rows(task: TaskSpec, answers: int, seed: int) -> list[dict[str, Any]]:
    """Unlabelled transitions for the teacher to answer: at least ``answers`` of them."""
    rows: list[dict[str, Any]] = []
    episodes = 0
    while len(rows) < answers:
        more = max(10, (answers - len(rows)) // 10)
        rows += collect(task, more, seed + POOL_SEED + episodes)
        episodes += more
    return rows[: max(answers, 1)]


def model_curve(
    task: TaskSpec,
    source: Any,
    bench: list[dict[str, Any]],
    make_model: Any,
    answers: tuple[int, ...] = ANSWERS,
    seed: int = 0,
    batch: int = 16,
) -> list[dict[str, Any]]:
    """The model's scores on ``bench`` after ``n`` of ``source``'s answers on a pool, for each ``n``."""
    pool = pool_rows(task, max(answers), seed)
    order = np.random.default_rng(seed).permutation(len(pool))
    pool = [pool[i] for i in order]
    features = features_of(task)  # what the task's runs train their model on
    xs, ys, phases = [], [], []
    for i in range(0, len(pool), batch):
        chunk = [row_query(i + j, r) for j, r in enumerate(pool[i : i + batch])]
        for q, v in zip(chunk, source.judge(chunk)):
            if v is None or v.error is not None or v.info.get("timeout"):
                continue
            xs.append(features(task, q.transition))
            ys.append(CLASSES.index(v.score))
            phases.append(task.phase(q.transition.before))
    x_bench = np.asarray([features(task, row_query(i, r).transition) for i, r in enumerate(bench)])
    oracle = np.asarray([r["oracle"] for r in bench])
    bench_phases = [r["phase"] for r in bench]
    decisive = oracle != 0
    curve = []
    for n in answers:
        n = min(n, len(ys))
        if n == 0:
            break
        model = make_model()
        model.fit(np.asarray(xs[:n], dtype=np.float32), np.asarray(ys[:n]))
        predicted = np.asarray(CLASSES)[model.predict(x_bench.astype(np.float32)).mean(axis=0).argmax(axis=1)]
        right = predicted == oracle
        per_phase = {}
        for p in sorted(set(bench_phases)):
            mask = decisive & np.asarray([b == p for b in bench_phases])
            per_phase[p] = {
                "accuracy": float(right[mask].mean()) if mask.any() else None,
                "n": int(mask.sum()),
                "answers": sum(ph == p for ph in phases[:n]),
            }
        by_class = [float(right[oracle == c].mean()) for c in (1, -1) if (oracle == c).any()]
        curve.append(
            {
                "answers": n,
                "accuracy": float(right[decisive].mean()) if decisive.any() else None,
                "balanced_accuracy": float(np.mean(by_class)) if by_class else None,
                "neutral_accuracy": float(right[~decisive].mean()) if (~decisive).any() else None,
                "per_phase": per_phase,
            }
        )
        if n == len(ys):
            break
    return curve


def curve_report(results: dict[str, Any]) -> str:
    """The markdown table of every source's model curve."""
    lines = [
        "",
        "Feedback model trained on n of the teacher's answers (a pool of other transitions), scored on the set "
        "against the oracle: accuracy on decisive transitions, balanced (good / bad), per phase (answers of that "
        "phase it learned from)",
        "",
        "| source | answers | accuracy | balanced | on the oracle's neutrals | per phase |",
        "|---|---|---|---|---|---|",
    ]
    pct = lambda x: "-" if x is None else f"{x:.0%}"  # noqa: E731
    for label, r in results["sources"].items():
        for p in r.get("model_curve", []):
            phases = ", ".join(f"{k} {pct(v['accuracy'])} ({v['answers']})" for k, v in p["per_phase"].items())
            lines.append(
                f"| {label} | {p['answers']} | {pct(p['accuracy'])} | {pct(p['balanced_accuracy'])} "
                f"| {pct(p['neutral_accuracy'])} | {phases} |"
            )
    return "\n".join(lines) + "\n"
