"""When to ask and how much teacher error the agent tolerates, on Lift (built on ``lafite compare``).

    python benchmarks/teachers.py [--steps 200000] [--seeds 0 1 2] [--arms k4 budget ...] [--plan]

Arms (all PPO with the rule oracle unless named otherwise, identical seeds):

* ``none``: the sparse-reward baseline (no teacher).
* ``k1``, ``k4``, ``k16``: ``every_k`` with k = 1, 4 (the paper), 16.
* ``budget``, ``uncertainty``: as many queries as ``k16`` is expected to use
  (``steps / 16 + steps / horizon``: every 16th step and each episode's end), spent by the
  ``budget`` schedule (constant rate) or the ``uncertainty`` schedule (``rate`` = that / steps).
* ``warmup``: k = 4 for the first quarter of the run, then no teacher: a quarter of ``k4``'s
  queries, all where ``k4``'s training success is still rising (it passes 39-58% by 40-60k of
  200k steps on 3 seeds; docs/results.md, "Why uncertainty asked less and taught nothing").
* ``warmup_k8``: k = 8 for the first half of the run, then no teacher: the same quarter of
  ``k4``'s queries, spread over twice as long.
* ``budget_decreasing``: ``budget``'s count on its ``decreasing`` profile (twice the mean rate at
  the start, none at the end): early queries like ``warmup``, without its stop.
* ``eps0.1`` ... ``eps0.4``: k = 4 with oracle ``mistake`` noise ε = 0.1, 0.2, 0.3, 0.4 (``k4`` is
  ε = 0): the error-tolerance curve.
* ``since_last_query``: k = 4 judged against the previous query (the paper) instead of the last
  verdict (README, "How it works": the reference state).

Writes the compare config, every run, ``summary.json`` / ``summary.md`` / ``compare.png`` to
``--out``, then prints a table (success, queries, queries as a fraction of ``k4``) and writes it
to ``benchmarks/results/teachers.{md,json}``. ``--plan`` writes the compare config and prints
the arms and an estimated run time without training. Reruns reuse finished runs and resume
interrupted ones; every finished run's small files are archived in
``benchmarks/results/teachers/<arm>-s<seed>/`` (``--commit`` commits each), so the sweep
continues on another machine.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
ENVS = 16
"""Envs per run: the sweep started under the 16-env default and keeps it for all its runs (Lift's
shipped configs use 32 since the PPO tuning sweep; docs/results.md)."""
STEPS_PER_S = 670.0  # measured: PPO training with the oracle, fast physics, 16 envs, 2 cores (docs/results.md)


def arms(steps: int, horizon: int) -> dict[str, dict]:
    q16 = math.ceil(steps / 16 + steps / horizon)
    every = {f"k{k}": {"feedback.schedule": {"name": "every_k", "k": k}} for k in (1, 4, 16)}
    return {
        "none": {"feedback.source": "none"},
        **every,
        "budget": {"feedback.schedule": {"name": "budget", "budget": q16}},
        "uncertainty": {"feedback.schedule": {"name": "uncertainty", "rate": round(q16 / steps, 6)}},
        "warmup": {"feedback.schedule": {"name": "warmup_then_stop", "k": 4, "stop_after": steps // 4}},
        "warmup_k8": {"feedback.schedule": {"name": "warmup_then_stop", "k": 8, "stop_after": steps // 2}},
        "budget_decreasing": {"feedback.schedule": {"name": "budget", "budget": q16, "profile": "decreasing"}},
        **{f"eps{e}": {"feedback.options": {"mistake": e, "seed": 1}} for e in (0.1, 0.2, 0.3, 0.4)},
        "since_last_query": {"feedback.reference": "since_last_query"},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--arms", nargs="+", help="a subset of the arms (default: all)")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "teachers"))
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--plan", action="store_true", help="write the compare config and print the plan only")
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's archived files")
    ap.add_argument("--report", action="store_true", help="train nothing: the table of the runs finished so far")
    a = ap.parse_args()

    table = arms(a.steps, a.horizon)
    chosen = a.arms or list(table)
    unknown = sorted(set(chosen) - set(table))
    if unknown:
        ap.error(f"unknown arm(s) {unknown}; valid: {list(table)}")
    spec = {
        "base": str(ROOT / "configs" / "lift_oracle.yaml"),
        "seeds": a.seeds,
        "set": {
            "train.total_steps": a.steps,
            "eval.episodes": a.eval_episodes,
            "env.horizon": a.horizon,
            "env.num_envs": ENVS,
        },
        "arms": [{"name": name, "set": table[name]} for name in chosen],
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "compare_teachers.yaml"
    cfg_path.write_text(yaml.safe_dump(spec, sort_keys=False))

    from lafite_core.experiments.compare import load_compare, run_compare

    load_compare(cfg_path)  # every (arm, seed) config validated before anything trains
    runs = len(chosen) * len(a.seeds)
    hours = runs * a.steps / STEPS_PER_S / 3600
    print(f"{len(chosen)} arms x {len(a.seeds)} seeds = {runs} runs of {a.steps} steps; ~{hours:.1f} h here")
    for name in chosen:
        print(f"  {name:<18} {json.dumps(table[name])}")
    if a.plan:
        print(f"compare config: {cfg_path}")
        return 0

    summary = run_compare(cfg_path, out, results=Path(a.results) / "teachers", commit=a.commit, report=a.report)
    res = Path(a.results)
    # a subset of the arms updates its rows of the table and keeps the others' (the figure is
    # the whole sweep's: `--report` redraws it from the archives)
    earlier = {}
    if a.arms and (res / "teachers.json").is_file():
        old = json.loads((res / "teachers.json").read_text())
        if old.get("steps") == a.steps and old.get("seeds") == a.seeds:
            earlier = {r["arm"]: r for r in old.get("arms", [])}
    ref = summary["arms"].get("k4", {}).get("queries_mean") or earlier.get("k4", {}).get("queries_mean")
    rows = []
    for name, s in summary["arms"].items():
        rows.append(
            {
                "arm": name,
                "overrides": table[name],
                "eval_success_mean": s["eval_success_mean"],
                "eval_success_std": s["eval_success_std"],
                "queries_mean": s["queries_mean"],
                "queries_vs_k4": s["queries_mean"] / ref if ref else None,
                "steps_to_50pct": [r["steps_to_50pct"] for r in s["runs"]],
            }
        )
    if earlier:
        fresh = {r["arm"]: r for r in rows}
        rows = [fresh.get(name) or earlier[name] for name in table if name in fresh or name in earlier]
    lines = [
        f"Lift, {a.steps} env steps, seeds {a.seeds}, {a.eval_episodes} deterministic eval episodes (teacher off)",
        "",
        "| arm | eval success (mean ± std) | queries / run | queries vs k4 | steps to 50% training success |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        frac = f"{r['queries_vs_k4']:.2f}" if r["queries_vs_k4"] is not None else "-"
        reach = ", ".join(str(x or "never") for x in r["steps_to_50pct"])
        lines.append(
            f"| {r['arm']} | {r['eval_success_mean']:.1%} ± {r['eval_success_std']:.1%} "
            f"| {r['queries_mean']:.0f} | {frac} | {reach} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    res.mkdir(parents=True, exist_ok=True)
    (res / "teachers.md").write_text(text)
    (res / "teachers.json").write_text(json.dumps({"steps": a.steps, "seeds": a.seeds, "arms": rows}, indent=2))
    if (out / "compare.png").is_file() and not earlier:
        shutil.copyfile(out / "compare.png", res / "teachers.png")
    print(f"figure: {res / 'teachers.png'}; table: {res / 'teachers.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
