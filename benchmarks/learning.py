"""Sparse-reward baseline vs the rule oracle on Lift, identical seeds and settings.

    python benchmarks/learning.py [--steps 200000] [--seeds 0 1 2] [--eval-episodes 100]

Each (arm, seed) is an ordinary run directory under --out (finished runs are reused). Prints a
markdown table and writes summary.json and results.md there: final evaluation success
(mean +- std over seeds), steps until the training success rate (mean of 3 iterations) first
reaches 50%, mean evaluation episode length.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

ARMS = {"baseline": "none", "oracle": "rule_oracle"}


def steps_to(metrics_csv: Path) -> int | None:
    from lafite_core.compare import steps_to_success

    return steps_to_success(list(csv.DictReader(open(metrics_csv))))


def run_arm(arm: str, seed: int, a: argparse.Namespace) -> dict:
    from lafite_core.config import load_config
    from lafite_core.training import train

    out = Path(a.out) / f"{arm}-seed{seed}"
    if (out / "eval.json").exists():
        return json.loads((out / "eval.json").read_text())
    if out.exists():
        raise SystemExit(f"{out} holds an unfinished run; delete it to rerun")
    overrides = [
        f"task={a.task}",
        f"feedback.source={ARMS[arm]}",
        f"train.total_steps={a.steps}",
        f"train.seed={seed}",
        f"eval.episodes={a.eval_episodes}",
        *a.set,
    ]
    cfg = load_config(a.config, overrides)
    return train(cfg, out, progress=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/lift_oracle.yaml")
    ap.add_argument("--task", default="lift")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="benchmarks/out/learning")
    a = ap.parse_args()
    summary: dict = {"settings": vars(a), "arms": {}}
    for arm in a.arms:
        per_seed = []
        for seed in a.seeds:
            ev = run_arm(arm, seed, a)
            run = Path(a.out) / f"{arm}-seed{seed}"
            per_seed.append(
                {
                    "seed": seed,
                    "eval_success": ev["success_rate"],
                    "eval_length": ev["mean_episode_length"],
                    "steps_to_50pct_train_success": steps_to(run / "metrics.csv"),
                }
            )
        succ = [p["eval_success"] for p in per_seed]
        summary["arms"][arm] = {
            "runs": per_seed,
            "eval_success_mean": float(np.mean(succ)),
            "eval_success_std": float(np.std(succ)),
            "eval_length_mean": float(np.mean([p["eval_length"] for p in per_seed])),
        }
    lines = [
        f"Lift, {a.steps} env steps, seeds {a.seeds}, {a.eval_episodes} deterministic evaluation episodes",
        "",
        "| arm | eval success (mean ± std) | eval episode length | steps to 50% training success (per seed) |",
        "|---|---|---|---|",
    ]
    for arm, s in summary["arms"].items():
        reach = ", ".join(str(p["steps_to_50pct_train_success"] or "never") for p in s["runs"])
        success = f"{s['eval_success_mean']:.1%} ± {s['eval_success_std']:.1%}"
        lines.append(f"| {arm} | {success} | {s['eval_length_mean']:.1f} | {reach} |")
    table = "\n".join(lines)
    print(table)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "results.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
