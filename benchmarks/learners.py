"""The off-policy learners (``train.learner: sac``, ``tqc``, ``crossq``) beside PPO: sparse baseline vs the rule oracle.

    python benchmarks/learners.py [--tasks lift door] [--seeds 0 1 2] [--steps 200000] [--commit] [--report]

Built on ``lafite compare``: per task, ``configs/lift_oracle_offpolicy.yaml`` with the task swapped
in, arms ``baseline`` (``feedback.source: none``) and ``oracle`` (and, with ``--arms``,
``oracle_no_anchor``: ``train.options.critic_anchor: false``), over ``--seeds``. Every finished
run's small files are archived in ``benchmarks/results/learners_<task>/<arm>-s<seed>/``
(``--commit`` commits each), so a rerun continues where the sweep stopped. PPO's rows are read
from ``benchmarks/results/learning.json`` (Lift) and ``tasks.json`` (the other tasks), the archive
of ``benchmarks/learning.py``. Prints a markdown table and writes ``benchmarks/results/learners.json``
and ``learners.md`` over every arm and seed archived for the tasks at these settings (a run of one
arm and seed reports the others too; other tasks' rows already in ``learners.json`` are kept): per
arm and seed the evaluation success, the env steps at which training success over the last 100
episodes first reaches 50% and 90%, the run's env steps per second and gradient steps per second
(from its ``metrics.csv``). ``--eval-at 102400`` also evaluates each run's checkpoint at that many
env steps (``model_102400.zip``, kept in ``--out``) with the same episodes,
into ``eval-model_102400-<N>ep.json`` in the archive, and adds the column (the issue's goal is
Lift at 100k env steps; checkpoints fall every ``checkpoint_every`` = 20,480). ``--set
train.learner=tqc`` (or ``crossq``) runs the arms with another learner; give it its own
``--results`` folder, and the table's learner column follows each run's ``config.yaml``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from statistics import mean, pstdev

import yaml

ROOT = Path(__file__).resolve().parents[1]
ARMS: dict[str, dict] = {
    "baseline": {"feedback.source": "none"},
    "oracle": {"feedback.source": "rule_oracle"},
    "oracle_no_anchor": {"feedback.source": "rule_oracle", "train.options.critic_anchor": False},
}
"""The arms over the shipped config (which sets ``critic_anchor: true``): no teacher, the oracle, and
the oracle with the critics on the task's observation alone (the first runs' setting)."""


def _speeds(run: Path) -> tuple[float | None, float | None]:
    """Env steps and gradient steps per second of wall time, from a run's ``metrics.csv``."""
    with open(run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not rows[-1].get("wall_s"):
        return None, None
    wall = float(rows[-1]["wall_s"])
    grads = rows[-1].get("gradient_steps")
    return int(rows[-1]["env_steps"]) / wall, (int(grads) / wall if grads else None)


def run_task(task: str, a: argparse.Namespace) -> dict:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.compare_report import _metrics as metrics_rows
    from lafite_core.experiments.compare_report import code_note, steps_to_success

    spec = {
        "base": str(ROOT / "configs" / "lift_oracle_offpolicy.yaml"),
        "seeds": a.seeds,
        "set": {"task": task, "train.total_steps": a.steps, "eval.episodes": a.eval_episodes},
        "arms": [{"name": arm, "set": sets} for arm, sets in ARMS.items() if arm in a.arms],
    }
    for kv in a.set:
        key, value = kv.split("=", 1)
        spec["set"][key] = yaml.safe_load(value)
    out = Path(a.out) / task
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "compare_learners.yaml"
    cfg.write_text(yaml.safe_dump(spec, sort_keys=False))
    archive = Path(a.results) / f"learners_{task}"
    summary = run_compare(cfg, out, results=archive, commit=a.commit, report=a.report)
    by_learner: dict[str, dict] = {}
    for arm, s in summary["arms"].items():
        runs = []
        for r in s["runs"]:
            run = archive / f"{arm}-s{r['seed']}"
            rows = metrics_rows(run)
            env_s, grad_s = _speeds(run)
            runs.append(
                {
                    "seed": r["seed"],
                    "eval_success": r["eval_success"],
                    "eval_length": r["eval_length"],
                    "steps_to_50pct_train_success": steps_to_success(rows, 0.5),
                    "steps_to_90pct_train_success": steps_to_success(rows, 0.9),
                    "env_steps_per_s": env_s,
                    "gradient_steps_per_s": grad_s,
                    "code": r["code"],
                }
            )
            if a.eval_at:
                at = eval_checkpoint(out / arm / f"seed{r['seed']}", run, a.eval_at, a.eval_episodes)
                runs[-1][f"eval_success_at_{a.eval_at}"] = at
        if not runs:
            continue
        learner = _learner(archive / f"{arm}-s{runs[0]['seed']}")
        by_learner.setdefault(learner, {})[arm] = {
            "runs": runs,
            "eval_success_mean": s["eval_success_mean"],
            "eval_success_std": s["eval_success_std"],
        }
    return {**by_learner, "code": code_note(summary)}


def _learner(run: Path) -> str:
    """The learner an archived run trained with (its ``config.yaml``'s ``train.learner``)."""
    return str(yaml.safe_load((run / "config.yaml").read_text())["train"].get("learner", "ppo"))


def eval_checkpoint(run: Path, archived: Path, steps: int, episodes: int) -> float | None:
    """The evaluation success of ``run``'s ``model_<steps>.zip`` (from the archive when done before;
    ``None`` when the run kept no such checkpoint)."""
    import shutil
    import tempfile

    from lafite_core.training.saved_runs import evaluate_run

    path = archived / f"eval-model_{steps}-{episodes}ep.json"
    if not path.is_file():
        model = run / f"model_{steps}.zip"
        if not model.is_file():
            return None
        with tempfile.TemporaryDirectory() as tmp:  # a run directory whose latest checkpoint is that one
            for f in (run / "config.yaml", model, model.with_suffix(".obs_norm.pkl")):
                if f.is_file():
                    shutil.copy(f, tmp)
            evaluate_run(tmp, episodes, output=path)
    return float(json.loads(path.read_text())["success_rate"])


def ppo_rows(task: str, results: Path) -> dict:
    """PPO's arms for ``task`` from ``benchmarks/learning.py``'s archive (``{}`` when not run)."""
    for name in ("learning.json", "tasks.json"):
        path = results / name
        if path.is_file():
            entry = json.loads(path.read_text()).get("tasks", {}).get(task)
            if entry:
                return {k: v for k, v in entry.items() if k in ARMS}
    return {}


def _mean_of(xs: list[float]) -> str:
    return f"{mean(xs):.0f}" if xs else "-"


NOT_LEARNERS = ("ppo", "code", "steps")
"""The keys of a task's entry in ``learners.json`` that are not an off-policy learner's arms."""


def table(per_task: dict, a: argparse.Namespace) -> str:
    lines = [
        f"{a.eval_episodes} deterministic eval episodes per seed (teacher off); env steps: "
        + ", ".join(f"{task} {entry.get('steps', a.steps):,}" for task, entry in per_task.items()),
        "",
        "| task | learner | arm | eval success (mean ± std) | per seed | steps to 50% / 90% training success "
        "| env steps/s | gradient steps/s |" + (f" eval at {a.eval_at} (per seed) |" if a.eval_at else ""),
        "|---|---|---|---|---|---|---|---|" + ("---|" if a.eval_at else ""),
    ]
    for task, entry in per_task.items():
        for learner in ("ppo", *sorted(k for k in entry if k not in NOT_LEARNERS)):
            for arm, s in entry.get(learner, {}).items():
                runs = s["runs"]
                succ = [r["eval_success"] for r in runs]
                seeds = ", ".join(f"s{r['seed']} {r['eval_success']:.0%}" for r in runs)
                reach = ", ".join(
                    f"s{r['seed']} {r.get('steps_to_50pct_train_success') or 'never'} / "
                    f"{r.get('steps_to_90pct_train_success', '-') or 'never'}"
                    for r in runs
                )
                env_s = [r["env_steps_per_s"] for r in runs if r.get("env_steps_per_s")]
                grad_s = [r["gradient_steps_per_s"] for r in runs if r.get("gradient_steps_per_s")]
                speeds = f"{_mean_of(env_s)} | {_mean_of(grad_s)}"
                if a.eval_at:
                    at = [r.get(f"eval_success_at_{a.eval_at}") for r in runs]
                    speeds += " | " + ", ".join(
                        f"s{r['seed']} " + ("-" if x is None else f"{x:.0%}") for r, x in zip(runs, at)
                    )
                lines.append(
                    f"| {task} | {learner} | {arm} | {mean(succ):.1%} ± {pstdev(succ):.1%} | {seeds} | {reach} "
                    f"| {speeds} |"
                )
    lines.append("")
    for task, entry in per_task.items():
        if entry.get("code"):
            learners = ", ".join(sorted(k for k in entry if k not in NOT_LEARNERS))
            lines.append(f"- {task}, {learners}: {entry['code']}")
    lines.append("- ppo rows: benchmarks/results/learning.md / tasks.md (their own code versions).")
    return "\n".join(lines) + "\n"


def archived_seeds(results: Path, task: str) -> set[int]:
    """The seeds of the runs archived for ``task``, any arm."""
    found = (re.fullmatch(r"(.+)-s(\d+)", d.name) for d in (results / f"learners_{task}").glob("*-s*"))
    return {int(m.group(2)) for m in found if m and m.group(1) in ARMS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["lift", "door"])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--arms", nargs="+", default=["baseline", "oracle"], choices=list(ARMS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every run")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "learners"))
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's archived files")
    ap.add_argument("--report", action="store_true", help="train nothing: the table of the runs finished so far")
    ap.add_argument("--eval-at", type=int, default=0, metavar="ENV_STEPS", help="also evaluate model_<ENV_STEPS>.zip")
    a = ap.parse_args()
    res = Path(a.results)
    per_task = {}
    for task in a.tasks:
        if not a.report:  # the asked runs (each archived as it finishes) ...
            run_task(task, argparse.Namespace(**{**vars(a), "eval_at": 0}))
        # ... then the table of every arm and seed archived for the task at these settings
        every = {"arms": list(ARMS), "seeds": sorted(set(a.seeds) | archived_seeds(res, task)), "report": True}
        rows = run_task(task, argparse.Namespace(**{**vars(a), **every}))
        per_task[task] = {"ppo": ppo_rows(task, res), "steps": a.steps, **rows}
    path = res / "learners.json"
    held = json.loads(path.read_text()).get("tasks", {}) if path.is_file() else {}
    per_task = {**{t: e for t, e in held.items() if t not in per_task}, **per_task}  # other tasks' rows kept
    text = table(per_task, a)
    print(text)
    res.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in vars(a).items() if k not in ("out", "results", "commit", "report")}
    path.write_text(json.dumps({"tasks": per_task, "settings": settings}, indent=2))
    (res / "learners.md").write_text(text)
    print(f"wrote {path} and {res / 'learners.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
