"""How many teacher answers does Lift need? A feedback model against the same budget alone.

    python benchmarks/label_efficiency.py [--task lift] [--arms model_1000 budget_1000 ...] [--seeds 0 1 2] [--commit]

Every arm is ``configs/lift_oracle.yaml`` (rule oracle, every_k k = 4, 32 envs, 200k env steps)
with one change:

* ``model_<n>``: ``feedback.model: {budget: n}``: the teacher answers ``n`` of the ~50,000
  scheduled queries, chosen where the ensemble disagrees; the model answers the others.
* ``budget_<n>``: the same ``n`` answers alone (``feedback.schedule: {name: budget, budget: n}``,
  no model): the control without a model.
* ``random_<n>``: the model, with the ``n`` questions chosen at random (``choose: random``).
* ``noisy_<n>`` / ``stochastic_<n>`` / ``text_<n>``: the model learning from the noisy oracle
  (``mistake: 0.2``), from B-Pref's stochastic teacher (``stochastic: 100``, its rationality per
  metre) or from the text-only judge (``text_rules``).
* ``every_k``: the reference, the oracle asked every query (~50,000 answers).
* a suffix ``_<variant>`` (e.g. ``model_200_early``) adds the :data:`VARIANTS` settings of
  ``feedback.model`` to a model arm: how its few answers are spread over the run.

``--task door`` (or any task) swaps the task into the same config; the model's settings are the
ones chosen on Lift's seed 3, so every Door seed is held out.

Each finished run's small files go to ``benchmarks/results/label_efficiency_<task>/`` (committed
with ``--commit``), so the sweep continues where it stopped, on any machine. Prints a markdown
table (eval success mean ± std with the per-seed values, answers) and writes
``benchmarks/results/label_efficiency.json`` (per arm and seed: ``eval_success``, ``answers``),
``.md`` and ``.png`` (eval success against answers; ``label_efficiency_<task>.*`` for a task
other than Lift).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
TEACHERS = {
    "model": {},
    "random": {"feedback.model.choose": "random"},
    "noisy": {"feedback.sources": {"rule_oracle": {"mistake": 0.2}}},
    # rationality per metre: 2 cm of progress is judged good 88% of the time, 5 cm 99%
    "stochastic": {"feedback.sources": {"rule_oracle": {"stochastic": 100.0}}},
    "text": {"feedback.source": "text_rules"},
}

VARIANTS = {
    "early": {"profile": "decreasing", "warmup": 20},
    "eager": {"profile": "decreasing", "warmup": 20, "agree": False},
    "dense": {"profile": "decreasing", "warmup": 10, "retrain_every": 5},
    "phase": {"balance": "phase"},
    "mix": {"random_share": 0.5},
    "phasewarm": {"balance": "phase", "warmup": 20},
    "phaseearly": {"balance": "phase", "profile": "decreasing", "warmup": 20},
}
"""Named ``feedback.model`` settings an arm's suffix adds (``model_200_early``)."""


def parse_arm(name: str) -> tuple[str, int, str] | None:
    """``model_200_early`` -> ``("model", 200, "early")``; None for a name of another shape."""
    m = re.fullmatch(r"([a-z]+)_(\d+)(?:_([a-z]+))?", name)
    return (m.group(1), int(m.group(2)), m.group(3) or "") if m else None


def arm_set(name: str) -> dict:
    """The ``--set`` overrides of arm ``name`` (``model_1000``, ``budget_200``, ``every_k`` ...)."""
    if name == "every_k":
        return {}
    parsed = parse_arm(name)
    ok = parsed and (parsed[0] in TEACHERS or (parsed[0] == "budget" and not parsed[2]))
    if not parsed or not ok or (parsed[2] and parsed[2] not in VARIANTS):
        raise SystemExit(
            f"unknown arm {name!r}: use every_k, budget_<n> or one of {sorted(TEACHERS)} + _<n>, "
            f"optionally + _<variant> of {sorted(VARIANTS)}"
        )
    kind, n, variant = parsed
    if kind == "budget":
        return {"feedback.schedule": {"name": "budget", "budget": n}}
    model: dict = {"budget": n, **VARIANTS.get(variant, {})}
    extra = dict(TEACHERS[kind])
    if "feedback.model.choose" in extra:
        model["choose"] = extra.pop("feedback.model.choose")
    return {"feedback.model": model, **extra}


def run(a: argparse.Namespace) -> dict:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.compare_report import code_note

    results = Path(a.results) / f"label_efficiency_{a.task}"
    runs: dict[str, list[dict]] = {}
    for seed in a.seeds:
        spec = {
            "base": str(ROOT / "configs" / "lift_oracle.yaml"),
            "seeds": [seed],
            "set": {"task": a.task, "train.total_steps": a.steps, "eval.episodes": a.eval_episodes},
            "arms": [{"name": arm, "set": arm_set(arm)} for arm in a.arms],
        }
        out = Path(a.out) / (f"s{seed}" if a.task == "lift" else f"{a.task}_s{seed}")
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
        summary = run_compare(out / "compare.yaml", out, results=results, commit=a.commit, report=a.report)
        for arm, s in summary["arms"].items():
            for r in s["runs"]:
                runs.setdefault(arm, []).append({**r, "answers": r.get("queries")})
    note = code_note({"arms": {arm: {"runs": rs} for arm, rs in runs.items()}})  # once, over every seed's runs
    return {"arms": runs, "code": [note] if note else []}


def table(entry: dict, a: argparse.Namespace) -> str:
    import numpy as np

    lines = [
        f"{a.task.capitalize()}, {a.steps} env steps, "
        f"{a.eval_episodes} deterministic eval episodes per seed (teacher off)",
        "",
        "| arm | teacher answers (mean) | eval success (mean ± std) | per seed |",
        "|---|---|---|---|",
    ]
    for arm, rs in entry["arms"].items():
        succ = [r["eval_success"] for r in rs]
        seeds = ", ".join(f"s{r['seed']} {r['eval_success']:.0%}" for r in rs)
        answers = np.mean([r["answers"] or 0 for r in rs])
        lines.append(f"| {arm} | {answers:,.0f} | {np.mean(succ):.1%} ± {np.std(succ):.1%} | {seeds} |")
    lines.append("")
    lines += [f"- {n}" for n in entry["code"]]
    return "\n".join(lines) + "\n"


def figure(entry: dict, a: argparse.Namespace, png: Path) -> None:
    """Eval success against the arms' answer budgets (log axis): a line of means per ``model_<n>``
    and ``budget_<n>`` series, every seed a dot; the other teachers at their budget; ``every_k``
    dashed. Nothing is drawn without a budgeted arm."""
    import os

    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: nothing global is touched

    series: dict[str, list[tuple[int, list[float]]]] = {}
    for arm, rs in entry["arms"].items():
        parsed = parse_arm(arm)
        if parsed:
            kind, n, variant = parsed
            series.setdefault(kind + (f"_{variant}" if variant else ""), []).append(
                (n, [100 * r["eval_success"] for r in rs])
            )
    if not series:
        return
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    if entry["arms"].get("every_k"):
        rs = entry["arms"]["every_k"]
        answers = np.mean([r["answers"] for r in rs if r["answers"]] or [0])
        ref = f"every_k (~{answers:,.0f} answers)" if answers else "every_k"
        ax.axhline(np.mean([100 * r["eval_success"] for r in rs]), color="grey", ls="--", lw=1, label=ref)
    partial = False
    for i, (kind, pts) in enumerate(sorted(series.items(), key=lambda kv: (kv[0] not in ("model", "budget"), kv[0]))):
        pts.sort()
        xs = [n for n, _ in pts]
        mark = "o" if len(pts) > 1 else "s"
        ax.plot(xs, [np.mean(v) for _, v in pts], f"-{mark}", color=f"C{i}", label=kind, ms=6)
        for n, v in pts:
            if len(v) < len(a.seeds):  # a mean of fewer seeds than asked for is hollow
                partial = True
                ax.plot(n, np.mean(v), mark, color=f"C{i}", ms=6, mfc="white")
            ax.plot([n] * len(v), v, ".", color=f"C{i}", alpha=0.5, ms=4)
    ax.set_xscale("log")
    ticks = sorted({n for pts in series.values() for n, _ in pts})
    ax.set_xticks(ticks, [f"{n:,}" for n in ticks])
    ax.minorticks_off()
    ax.set_ylim(-3, 103)
    ax.set_xlabel("teacher answers: the arm's budget (log)")
    ax.set_ylabel("eval success % (mean line; dots: seeds)")
    seeds = ", ".join(map(str, a.seeds))
    title = f"{a.task.capitalize()}, {a.steps:,} env steps, seeds {seeds}" + (" (hollow: not every seed yet)" * partial)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    tmp = png.with_name(f".{png.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, png)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift", help="the task swapped into configs/lift_oracle.yaml")
    ap.add_argument("--arms", nargs="+", default=["model_1000", "model_200", "budget_1000", "random_1000"])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "label_efficiency"))
    ap.add_argument("--results", default=str(RESULTS))
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's archived files")
    ap.add_argument("--report", action="store_true", help="train nothing: the table of the runs finished so far")
    a = ap.parse_args()
    entry = run(a)
    text = table(entry, a)
    print(text)
    res = Path(a.results)
    # seeds 0-2 are held out; seed 3 chose the settings ("tuning"); a partial held-out set says its seeds
    which = "_".join(map(str, a.seeds))
    held = "label_efficiency" if sorted(a.seeds) == [0, 1, 2] else f"label_efficiency_s{which}"
    name = f"label_efficiency_tuning_s{which}" if 3 in a.seeds else held
    if a.task != "lift":
        name = name.replace("label_efficiency", f"label_efficiency_{a.task}")
    (res / f"{name}.json").write_text(json.dumps({**entry, "seeds": a.seeds, "steps": a.steps}, indent=2))
    (res / f"{name}.md").write_text(text)
    if entry["arms"]:
        figure(entry, a, res / f"{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
