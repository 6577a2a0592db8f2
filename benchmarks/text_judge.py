"""Does an LLM that follows Lafite's prompt exactly teach? The text-only judge against the oracle.

    python benchmarks/text_judge.py [--tasks lift door] [--seeds 0 1 2] [--commit] [--report]

Per task, over ``--seeds`` (all from ``configs/lift_oracle.yaml`` with the task swapped in, as
``benchmarks/learning.py`` runs the oracle):

* ``oracle``: the rule oracle (privileged state), trained again here: runs of other code or on
  another machine are other runs (the physics kernel is compiled for the host), and the arms of
  one table must differ only by the teacher.
* ``text_rules``: the same rules applied to the scene text alone, in process.
* ``llm_http``: ``llm_openai`` exactly as ``configs/lift_openai.yaml`` ships it, apart from the URL:
  a loopback OpenAI-compatible server (:mod:`lafite_rule_oracle.text_server`) in which the same
  text-only judge answers after 0.05 s.
* ``llm_http_0.5s``: the same at 0.5 s per answer, on the first seed only (training speed).

``--arms`` runs some of them only. ``--results benchmarks/results/text_judge_v2`` holds the runs since
the rule check states each compared change to 0.1 um (the runs before it, with 0.1 mm, stay in
``benchmarks/results/text_judge_<task>/``: a run is matched by its config, not its code).

Every finished run's small files are archived in ``benchmarks/results/text_judge_<task>/`` (each
committed with ``--commit``), so the sweep continues where it stopped on any machine. Prints a
markdown table (eval success mean ± std with the per-seed values, episode length, training
speed against the oracle's) and writes ``benchmarks/results/text_judge.json`` / ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
LATENCY = {"llm_http": 0.05, "llm_http_0.5s": 0.5}
PORTS = {"llm_http": 18451, "llm_http_0.5s": 18452}
"""Fixed loopback ports: the URL is part of a run's config, so a rerun matches its archived runs."""
TASK_SET = {"door": {"env.num_envs": 16}}
"""Per-task settings (``benchmarks/learning.py``'s Door ran on 16 envs: 100% vs 0%)."""


def shipped_llm_options() -> dict:
    """``configs/lift_openai.yaml``'s ``llm_openai`` options; the rest of it must be lift_oracle.yaml's."""
    llm = yaml.safe_load((ROOT / "configs" / "lift_openai.yaml").read_text())
    oracle = yaml.safe_load((ROOT / "configs" / "lift_oracle.yaml").read_text())
    from lafite_core.config import config_from_dict, dump_config

    a, b = config_from_dict(llm), config_from_dict(oracle)
    a.feedback.source, a.feedback.sources = b.feedback.source, b.feedback.sources
    if dump_config(a) != dump_config(b):
        raise SystemExit("configs/lift_openai.yaml differs from lift_oracle.yaml beyond the teacher: not a fair arm")
    return llm["feedback"]["sources"]["llm_openai"]


def arms(seed: int, first: int, names: list[str] | None = None) -> list[dict]:
    """The arms on ``seed`` (``llm_http_0.5s`` on the ``first`` seed only), those in ``names`` if given."""
    llm = shipped_llm_options()
    out = [
        {"name": "oracle", "set": {"feedback.source": "rule_oracle"}},
        {"name": "text_rules", "set": {"feedback.source": "text_rules"}},
    ]
    for name, port in PORTS.items():
        if name == "llm_http_0.5s" and seed != first:
            continue
        url = f"http://127.0.0.1:{port}/v1"
        out.append(
            {"name": name, "set": {"feedback.source": "llm_openai", "feedback.options": {**llm, "base_url": url}}}
        )
    return [arm for arm in out if names is None or arm["name"] in names]


SAME_RUN = (
    "env_steps", "episodes", "success_rate", "mean_env_return", "mean_episode_length", "mean_feedback",
    "queries", "good", "bad", "neutral", "learning_rate", "action_std", "value_loss", "surrogate_loss",
)  # fmt: skip
"""The ``metrics.csv`` columns that say two runs trained alike (not timing, not the LLM's token counts)."""


def same_run(run: Path, oracle: Path) -> bool | None:
    """Whether ``run`` trained exactly as ``oracle`` did (every :data:`SAME_RUN` column of every
    row equal, and the same evaluation episodes); ``None`` when either is not archived."""
    if not (run / "metrics.csv").is_file() or not (oracle / "metrics.csv").is_file():
        return None

    def rows(d: Path) -> list[list[str]]:
        with open(d / "metrics.csv", newline="") as fh:
            return [[r[k] for k in SAME_RUN] for r in csv.DictReader(fh)]

    def episodes(d: Path) -> Any:
        return json.loads((d / "eval.json").read_text()).get("per_episode")

    return rows(run) == rows(oracle) and episodes(run) == episodes(oracle)


def run_task(task: str, a: argparse.Namespace) -> dict:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.compare_report import code_note
    from lafite_rule_oracle.text_server import TextJudgeServer

    results = Path(a.results) / f"text_judge_{task}"
    llm = shipped_llm_options()
    wanted = [n for n in PORTS if not a.report and (a.arms is None or n in a.arms)]  # a report asks nothing
    servers = [TextJudgeServer(task, models=(llm["model"],), latency_s=LATENCY[n], port=PORTS[n]) for n in wanted]
    runs: dict[str, list[dict]] = {}
    try:
        for seed in a.seeds:
            spec = {
                "base": str(ROOT / "configs" / "lift_oracle.yaml"),
                "seeds": [seed],
                "set": {"task": task, "train.total_steps": a.steps, "eval.episodes": a.eval_episodes}
                | TASK_SET.get(task, {}),
                "arms": arms(seed, a.seeds[0], a.arms),
            }
            out = Path(a.out) / task / f"s{seed}"
            out.mkdir(parents=True, exist_ok=True)
            (out / "compare.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
            summary = run_compare(out / "compare.yaml", out, results=results, commit=a.commit, report=a.report)
            for arm, s in summary["arms"].items():
                for r in s["runs"]:
                    wall = results / f"{arm}-s{r['seed']}" / "wall.json"
                    r["wall_s"] = json.loads(wall.read_text())["wall_s"] if wall.is_file() else None
                    r["same_as_oracle"] = same_run(results / f"{arm}-s{r['seed']}", results / f"oracle-s{r['seed']}")
                    runs.setdefault(arm, []).append(r)
    finally:
        for s in servers:
            s.close()
    return {"arms": runs, "code": code_note({"arms": {arm: {"runs": rs} for arm, rs in runs.items()}})}


def table(per_task: dict, a: argparse.Namespace) -> str:
    import numpy as np

    lines = [
        f"{a.eval_episodes} deterministic eval episodes per seed (teacher off), {a.steps} env steps, seeds {a.seeds}",
        "",
        "| task | arm | eval success (mean ± std) | per seed | eval episode length | wall time vs oracle (same seed) "
        "| the oracle's run exactly (same seed) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, entry in per_task.items():
        oracle_wall = {r["seed"]: r["wall_s"] for r in entry["arms"].get("oracle", [])}
        for arm, rs in entry["arms"].items():
            succ = [r["eval_success"] for r in rs]
            seeds = ", ".join(f"s{r['seed']} {r['eval_success']:.0%}" for r in rs)
            speed = ", ".join(
                f"s{r['seed']} {r['wall_s'] / oracle_wall[r['seed']]:.2f}x"
                for r in rs
                if r.get("wall_s") and oracle_wall.get(r["seed"])
            )
            same = "-" if arm == "oracle" else ", ".join(f"s{r['seed']} {_yes(r.get('same_as_oracle'))}" for r in rs)
            lines.append(
                f"| {task} | {arm} | {np.mean(succ):.1%} ± {np.std(succ):.1%} | {seeds} "
                f"| {np.mean([r['eval_length'] for r in rs]):.1f} | {speed or '-'} | {same} |"
            )
    lines.append("")
    lines += [f"- {task}: {entry['code']}" for task, entry in per_task.items() if entry.get("code")]
    return "\n".join(lines) + "\n"


def _yes(same: bool | None) -> str:
    return "?" if same is None else "yes" if same else "no"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["lift", "door"])
    ap.add_argument("--arms", nargs="+", choices=["oracle", "text_rules", *PORTS], help="some arms only (default: all)")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "text_judge"))
    ap.add_argument("--results", default=str(RESULTS))
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's archived files")
    ap.add_argument("--report", action="store_true", help="train nothing: the table of the runs finished so far")
    a = ap.parse_args()
    per_task = {task: run_task(task, a) for task in a.tasks}
    text = table(per_task, a)
    print(text)
    res = Path(a.results)
    (res / "text_judge.json").write_text(json.dumps({"tasks": per_task, "seeds": a.seeds, "steps": a.steps}, indent=2))
    (res / "text_judge.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
