"""Sparse-reward baseline vs the rule oracle, identical seeds and settings, on one or more tasks.

    python benchmarks/learning.py [--tasks lift] [--steps 200000] [--seeds 0 1 2] [--commit]

Built on ``lafite compare``: per task, the arms ``baseline`` (``feedback.source: none``) and
``oracle`` (``rule_oracle``) over ``--seeds``, from ``configs/lift_oracle.yaml`` with the task
swapped in. Every finished run's small files are archived in
``benchmarks/results/learning_<task>/<arm>-s<seed>/`` (``--commit`` commits each one), so a rerun
on any machine continues where the sweep stopped. Prints a markdown table and writes
``benchmarks/results/learning.json`` (Lift alone) or ``tasks.json`` (any other tasks), and each
task's curves over seeds as ``learning_<task>.png``: per-seed
and mean +- std evaluation success, steps until the training success rate (over the last 100
episodes) first reaches 50%, mean evaluation episode length. ``tasks.json`` keeps the tasks not
run this time, each with the settings it was run with (``--set env.horizon=200`` for one task
leaves the others' rows as they were).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
ARMS = {"baseline": "none", "oracle": "rule_oracle"}
TASK_ORDER = ["lift", "door", "pick_place_can", "stack", "nut_assembly_square"]


def run_task(task: str, a: argparse.Namespace) -> dict:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.compare_report import code_note

    spec = {
        "base": str(ROOT / "configs" / "lift_oracle.yaml"),
        "seeds": a.seeds,
        "set": {"task": task, "train.total_steps": a.steps, "eval.episodes": a.eval_episodes},
        "arms": [{"name": arm, "set": {"feedback.source": src}} for arm, src in ARMS.items() if arm in a.arms],
    }
    for kv in a.set:
        key, value = kv.split("=", 1)
        spec["set"][key] = yaml.safe_load(value)
    out = Path(a.out) / task
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "compare_learning.yaml"
    cfg.write_text(yaml.safe_dump(spec, sort_keys=False))
    summary = run_compare(cfg, out, results=Path(a.results) / f"learning_{task}", commit=a.commit, report=a.report)
    if (out / "compare.png").is_file():  # the curves over seeds, next to the table
        shutil.copyfile(out / "compare.png", Path(a.results) / f"learning_{task}.png")
    return {
        arm: {
            "runs": [
                {
                    "seed": r["seed"],
                    "eval_success": r["eval_success"],
                    "eval_length": r["eval_length"],
                    "steps_to_50pct_train_success": r["steps_to_50pct"],
                    "code": r["code"],
                }
                for r in s["runs"]
            ],
            "eval_success_mean": s["eval_success_mean"],
            "eval_success_std": s["eval_success_std"],
            "eval_length_mean": s["eval_length_mean"],
        }
        for arm, s in summary["arms"].items()
    } | {"code": code_note(summary)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["lift"])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every run")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "learning"))
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's archived files")
    ap.add_argument("--report", action="store_true", help="train nothing: the table of the runs finished so far")
    a = ap.parse_args()
    settings = {k: v for k, v in vars(a).items() if k not in ("out", "results", "commit", "report", "tasks")}
    per_task = {task: {**run_task(task, a), "settings": settings} for task in a.tasks}
    name = "learning" if a.tasks == ["lift"] else "tasks"
    res = Path(a.results)
    res.mkdir(parents=True, exist_ok=True)
    if name == "tasks" and (res / "tasks.json").is_file():
        earlier = json.loads((res / "tasks.json").read_text())
        old_settings = earlier.get("settings", {})  # files written before tasks kept their own settings
        kept = {t: {"settings": old_settings, **v} for t, v in earlier.get("tasks", {}).items() if t not in per_task}
        per_task = {**kept, **per_task}
    order = [t for t in TASK_ORDER if t in per_task] + [t for t in per_task if t not in TASK_ORDER]
    per_task = {t: per_task[t] for t in order}  # one row order, whichever task ran last
    lines = [
        f"{a.eval_episodes} deterministic eval episodes per seed (teacher off); env steps and settings per task below",
        "",
        "| task | arm | eval success (mean ± std) | per seed | eval episode length | steps to 50% training success |",
        "|---|---|---|---|---|---|",
    ]
    for task, entry in per_task.items():
        arms = {k: v for k, v in entry.items() if k not in ("settings", "code")}
        for arm, s in arms.items():
            seeds = ", ".join(f"s{r['seed']} {r['eval_success']:.0%}" for r in s["runs"])
            reach = ", ".join(f"s{r['seed']} {r['steps_to_50pct_train_success'] or 'never'}" for r in s["runs"])
            lines.append(
                f"| {task} | {arm} | {s['eval_success_mean']:.1%} ± {s['eval_success_std']:.1%} | {seeds} "
                f"| {s['eval_length_mean']:.1f} | {reach} |"
            )
    lines.append("")
    for task, entry in per_task.items():
        st = entry["settings"]
        extra = f", {' '.join(st['set'])}" if st.get("set") else ""
        code = f" {entry['code']}" if entry.get("code") else ""
        lines.append(f"- {task}: {st.get('steps')} env steps, seeds {st.get('seeds')}{extra}.{code}")
    text = "\n".join(lines) + "\n"
    print(text)
    (res / f"{name}.json").write_text(json.dumps({"tasks": per_task}, indent=2))
    (res / f"{name}.md").write_text(text)
    print(f"wrote {res / (name + '.json')} and {res / (name + '.md')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
