"""Does saying what to do teach faster than saying whether it was good? Advice against verdicts only.

    python benchmarks/advice.py [--arms verdicts advice noisy_advice] [--seeds 0 1 2] [--commit] [--report]

Every arm is ``configs/lift_oracle.yaml`` (rule oracle, every_k k = 4, 32 envs, 200k env steps), so
every arm gets the same teacher answers; one change each:

* ``verdicts``: as shipped (no advice).
* ``advice``: ``feedback.advice: reward``: each verdict also carries the oracle's direction toward
  the phase target, and each action until the next query earns ``advice_weight`` (0.1) x its
  agreement with it.
* ``noisy_advice``: the same with each advised axis flipped with probability 0.2
  (``advice_mistake: 0.2``; the verdicts stay exact).
* ``loss``: ``feedback.advice: loss``: the same advice used by PPO's auxiliary pass instead (the
  policy's mean pulled toward the action taken + ``advice_step`` along the advice, weight
  ``advice_weight`` annealed to 0), no reward term.
* ``noisy_loss``: ``loss`` with ``advice_mistake: 0.2``.
* ``<arm>_200`` (``verdicts_200``, ``advice_200``, ``loss_200``, ``noisy_advice_200``,
  ``noisy_loss_200``): the arm with a feedback model and 200 teacher answers
  (``feedback.model: {budget: 200}``), the model answering the other queries, its advice learned
  from the teacher's (the issue's goal: >= 90% with <= 200 answers, with noisy advice).
* a suffix ``_w<tenths>`` / ``_s<tenths>`` on any arm sets ``advice_weight`` / ``advice_step``
  (``noisy_advice_w03``: weight 0.3 instead of 0.1; ``loss_200_s05``: step 0.5 instead of 0.2), and
  ``_phase`` on a ``_200`` arm asks the teacher about the phase with the fewest answers first
  (``feedback.model.balance: phase``), for probes on the tuning seed.

``--task stack --steps 1000000`` runs the same arms on another task (the config with ``task``
swapped, as ``benchmarks/learning.py`` does); its table and runs are named ``advice_<task>``.

Each finished run's small files go to ``benchmarks/results/advice_<task>/`` (``--commit`` commits
them), so the sweep continues where it stopped, on any machine. Prints a markdown table (eval
success mean ± std with the per-seed values, env steps to 50% training success per seed) and writes
``benchmarks/results/advice.json`` / ``.md`` (``advice_tuning_s3`` for the tuning seed,
``advice_s<seeds>`` for part of the held-out seeds).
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
ARMS = {
    "verdicts": {},
    "advice": {"feedback.advice": "reward"},
    "noisy_advice": {"feedback.advice": "reward", "feedback.sources": {"rule_oracle": {"advice_mistake": 0.2}}},
    "loss": {"feedback.advice": "loss"},
    "noisy_loss": {"feedback.advice": "loss", "feedback.sources": {"rule_oracle": {"advice_mistake": 0.2}}},
}
ARMS.update({f"{arm}_200": {**s, "feedback.model": {"budget": 200}} for arm, s in list(ARMS.items())})
TUNING = {"w": "feedback.advice_weight", "s": "feedback.advice_step"}
"""Suffixes that set one number, in tenths: ``_w03`` advice_weight 0.3, ``_s05`` advice_step 0.5;
``_phase`` on a ``_200`` arm sets ``feedback.model.balance: phase``."""
SUFFIX = r"[ws]\d+|phase"


def arm_set(name: str) -> dict:
    """The ``--set`` overrides of arm ``name``: an arm of :data:`ARMS`, then any :data:`TUNING` suffixes."""
    base, *tuned = name.split("_")
    while tuned and not re.fullmatch(SUFFIX, tuned[0]):
        base, tuned = f"{base}_{tuned[0]}", tuned[1:]
    model = ARMS.get(base, {}).get("feedback.model")
    if base not in ARMS or not all(re.fullmatch(SUFFIX, t) for t in tuned) or ("phase" in tuned and not model):
        raise SystemExit(
            f"unknown arm {name!r}: use one of {sorted(ARMS)}, optionally + _w<tenths> / _s<tenths> "
            "(+ _phase on a _200 arm)"
        )
    out = {**ARMS[base], **{TUNING[t[0]]: int(t[1:]) / 10 for t in tuned if t != "phase"}}
    if "phase" in tuned:
        out["feedback.model"] = {**model, "balance": "phase"}
    return out


def run(a: argparse.Namespace) -> dict:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.compare_report import code_note

    sets = {arm: arm_set(arm) for arm in a.arms}
    results = Path(a.results) / f"advice_{a.task}"
    runs: dict[str, list[dict]] = {}
    for seed in a.seeds:
        spec = {
            "base": str(ROOT / "configs" / "lift_oracle.yaml"),
            "seeds": [seed],
            "set": {"train.total_steps": a.steps, "eval.episodes": a.eval_episodes}
            | ({"task": a.task} if a.task != "lift" else {}),
            "arms": [{"name": arm, "set": sets[arm]} for arm in a.arms],
        }
        out = Path(a.out) / (f"s{seed}" if a.task == "lift" else f"{a.task}-s{seed}")
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
        summary = run_compare(out / "compare.yaml", out, results=results, commit=a.commit, report=a.report)
        for arm, s in summary["arms"].items():
            runs.setdefault(arm, []).extend(s["runs"])
    note = code_note({"arms": {arm: {"runs": rs} for arm, rs in runs.items()}})  # once, over every seed's runs
    return {"arms": runs, "code": [note] if note else []}


def table(entry: dict, a: argparse.Namespace) -> str:
    import numpy as np

    lines = [
        f"{a.task.replace('_', ' ').capitalize()}, {a.steps} env steps, every_k k = 4 (the same answers in every arm), "
        f"{a.eval_episodes} deterministic eval episodes per seed (teacher off)",
        "",
        "| arm | eval success (mean ± std) | per seed | env steps to 50% training success |",
        "|---|---|---|---|",
    ]
    for arm, rs in entry["arms"].items():
        succ = [r["eval_success"] for r in rs]
        seeds = ", ".join(f"s{r['seed']} {r['eval_success']:.0%}" for r in rs)
        half = ", ".join(f"s{r['seed']} {r['steps_to_50pct'] or 'never'}" for r in rs)
        lines.append(f"| {arm} | {np.mean(succ):.1%} ± {np.std(succ):.1%} | {seeds} | {half} |")
    lines.append("")
    lines += [f"- {n}" for n in entry["code"]]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arms", nargs="+", default=list(ARMS))
    ap.add_argument("--task", default="lift", help="a task name (lafite tasks lists them); default lift")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "advice"))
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
    name = "advice" if a.task == "lift" else f"advice_{a.task}"
    name = name if a.seeds == [0, 1, 2] else (f"{name}_tuning_s{which}" if 3 in a.seeds else f"{name}_s{which}")
    (res / f"{name}.json").write_text(json.dumps({**entry, "seeds": a.seeds, "steps": a.steps}, indent=2))
    (res / f"{name}.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
