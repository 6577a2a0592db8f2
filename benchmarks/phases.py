"""Where a run's policy is stuck, from its feedback log: the teacher's phases and verdicts over training.

    python benchmarks/phases.py RUN_DIR [RUN_DIR ...] [--span 50000] [--last 6000] [--out FILE.json]

For each ``lafite train`` run directory (``config.yaml``, ``feedback.jsonl``, ``metrics.csv``; any
learner, any teacher that logs the scene), per ``--span`` env steps: the training success (over the
episodes that ended in the span, from ``metrics.csv``), the queries, the share of them in each phase
the teacher inferred (approach, grasp, then the task's own), the share of each verdict, and the
median distance from the gripper to the task's ``reach`` object after the motion, and its two parts:
the horizontal offset from the object's vertical axis and the height over the object's centre (a
policy that hovers beside the object, or has come down beside it, shows there); and the grasps:
from one query of an env to its next in the episode, how many grasped the object and how many
lost it (not counting a solve), and at the grasp the median offset from
the object's axis and the finger opening (a pinch of an edge is off the axis with the fingers
closer than the object is wide, and is lost as it is carried); the motions that solved the task,
and how many of them with the object held neither at the reference state nor at the env's
previous query (pushed, or grasped and solved within one motion, as Lift's lift is), and at the
solve the median horizontal offset of the carried object from its goal's axis (cubeA on cubeB:
under 2 cm; robosuite's Stack success is cubeA's centre 4 cm over the table, touching cubeB and
not grasped, so cubeA shoved or dropped to lean on cubeB's side counts, 4-5 cm off). Over the last
``--last`` queries: each phase's share and its commonest answers (numbers in them replaced by
``N``), which say what the teacher keeps seeing. Prints the tables and writes ``--out`` (default
``benchmarks/out/phases.json``).

``feedback.jsonl`` counts vector steps; a record's env steps are its ``step`` times ``env.num_envs``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
from collections import Counter
from pathlib import Path
from statistics import median

import yaml

VERDICTS = ("good", "bad", "neutral")


def _records(path: Path):
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                yield json.loads(line)
            except json.JSONDecodeError:  # a torn last line of a killed run
                continue


def _success_per_span(run: Path, span: int) -> dict[int, float]:
    """Training success per span: the episode-weighted mean of ``metrics.csv``'s rows in it."""
    done: dict[int, list[float]] = {}
    with open(run / "metrics.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            eps = int(r["episodes"] or 0)
            if eps:
                acc = done.setdefault((int(r["env_steps"]) - 1) // span, [0.0, 0.0])
                acc[0] += float(r["success_rate"]) * eps
                acc[1] += eps
    return {k: s / n for k, (s, n) in done.items()}


def analyse(run: Path, span: int, last: int) -> dict:
    from lafite_core.envs.tasks import builtin_task

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    task = builtin_task(cfg["task"])
    envs = int(cfg["env"]["num_envs"])
    spans: dict[int, dict] = {}
    tail: list[tuple[str, str]] = []
    held: dict[object, tuple[tuple, bool]] = {}
    for r in _records(run / "feedback.jsonl"):
        k = int(r["step"]) * envs // span
        s = spans.setdefault(
            k,
            {"queries": 0, "phases": Counter(), "verdicts": Counter(), "dist": [], "xy": [], "z": []}
            | {"lost": 0, "grasp_xy": [], "grasp_open": [], "solves": 0, "not_held": 0, "solve_xy": []},
        )
        s["queries"] += 1
        s["phases"][r.get("phase")] += 1
        s["verdicts"][r.get("verdict")] += 1
        after = (r.get("after") or {}).get("objects") or {}
        if "gripper" in after and task.reach in after:
            g, o = after["gripper"], after[task.reach]
            s["dist"].append(math.dist(g, o))
            s["xy"].append(math.dist(g[:2], o[:2]))
            s["z"].append(g[2] - o[2])
        # grasps from one query to the env's next in the episode (not from the reference state:
        # under the anchored reference it stays put on a 0, and a long hold would count again)
        now = r.get("after") or {}
        episode = (r.get("env"), int(r["step"]) - int(r.get("episode_step") or 0))
        was = held.get(r.get("env"), (None, False))
        was_held = was[1] if was[0] == episode else False
        held[r.get("env")] = (episode, bool(now.get("grasped")))
        before = r.get("before") or {}
        if now.get("success") and not before.get("success"):
            s["solves"] += 1
            s["not_held"] += not (was_held or before.get("grasped"))
            if task.carry in after and task.goal in after:
                s["solve_xy"].append(math.dist(after[task.carry][:2], after[task.goal][:2]))
        if was_held and not now.get("grasped") and not now.get("success"):
            s["lost"] += 1
        elif now.get("grasped") and not was_held and "gripper" in after and task.reach in after:
            s["grasp_xy"].append(math.dist(after["gripper"][:2], after[task.reach][:2]))
            if now.get("gripper_opening") is not None:
                s["grasp_open"].append(float(now["gripper_opening"]))
        tail.append((str(r.get("phase")), re.sub(r"-?\d+(\.\d+)?", "N", str(r.get("response", "")))[:100]))
        if len(tail) > 2 * last:
            del tail[:-last]
    tail = tail[-last:]
    success = _success_per_span(run, span)
    rows = []
    for k in sorted(spans):
        s = spans[k]
        n = s["queries"]
        rows.append(
            {
                "env_steps_from": k * span,
                "env_steps_to": (k + 1) * span,
                "train_success": success.get(k),
                "queries": n,
                "phases": {p: s["phases"][p] / n for p in task.phases},
                "verdicts": {v: s["verdicts"][v] / n for v in VERDICTS},
                "median_gripper_to_reach_m": median(s["dist"]) if s["dist"] else None,
                "median_gripper_off_axis_m": median(s["xy"]) if s["xy"] else None,
                "median_gripper_height_m": median(s["z"]) if s["z"] else None,
                "grasps": len(s["grasp_xy"]),
                "grasps_lost": s["lost"],
                "median_grasp_off_axis_m": median(s["grasp_xy"]) if s["grasp_xy"] else None,
                "median_grasp_opening_m": median(s["grasp_open"]) if s["grasp_open"] else None,
                "solves": s["solves"],
                "solves_not_held": s["not_held"],
                "median_solve_off_goal_m": median(s["solve_xy"]) if s["solve_xy"] else None,
            }
        )
    phases = Counter(p for p, _ in tail)
    answers = {
        p: [{"share": c / phases[p], "answer": a} for (q, a), c in Counter(tail).most_common() if q == p][:4]
        for p in task.phases
        if phases[p]
    }
    return {
        "run": str(run),
        "task": task.name,
        "learner": cfg.get("train", {}).get("learner", "ppo"),
        "source": cfg.get("feedback", {}).get("source"),
        "reach": task.reach,
        "spans": rows,
        "last": {"queries": len(tail), "phases": {p: phases[p] / max(len(tail), 1) for p in task.phases}},
        "last_answers": answers,
    }


def table(res: dict, last: int) -> str:
    phases = list(res["spans"][0]["phases"]) if res["spans"] else []
    head = ["env steps", "train success", "queries", *phases, *VERDICTS, f"gripper to {res['reach']} (median)"]
    head += ["off its axis", "over its centre", "grasps / lost", "grasp: off axis", "fingers apart"]
    head += ["solves / not held", "solve: off the goal's axis"]
    lines = [
        f"{res['run']}: {res['task']}, {res['learner']}, teacher {res['source']}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in res["spans"]:
        ts = "-" if r["train_success"] is None else f"{100 * r['train_success']:.1f}%"
        d = [
            "-" if r.get(key) is None else f"{100 * r[key]:.1f} cm"
            for key in ("median_gripper_to_reach_m", "median_gripper_off_axis_m", "median_gripper_height_m")
        ]
        d.append(f"{r.get('grasps', 0)} / {r.get('grasps_lost', 0)}")
        d += [
            "-" if r.get(key) is None else f"{100 * r[key]:.1f} cm"
            for key in ("median_grasp_off_axis_m", "median_grasp_opening_m")
        ]
        d.append(f"{r.get('solves', 0)} / {r.get('solves_not_held', 0)}")
        d.append("-" if r.get("median_solve_off_goal_m") is None else f"{100 * r['median_solve_off_goal_m']:.1f} cm")
        cells = [f"{r['env_steps_from'] // 1000}-{r['env_steps_to'] // 1000}k", ts, str(r["queries"])]
        cells += [f"{100 * r['phases'][p]:.0f}%" for p in phases] + [f"{100 * r['verdicts'][v]:.0f}%" for v in VERDICTS]
        lines.append("| " + " | ".join([*cells, *d]) + " |")
    lines += ["", f"Last {res['last']['queries']} queries (of the last {last} asked):"]
    for p, share in res["last"]["phases"].items():
        common = "; ".join(f"{100 * a['share']:.0f}% {a['answer']!r}" for a in res["last_answers"].get(p, []))
        lines.append(f"- {p}: {100 * share:.0f}%" + (f": {common}" if common else ""))
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="lafite train run directories")
    ap.add_argument("--span", type=int, default=50_000, help="env steps per row")
    ap.add_argument("--last", type=int, default=6_000, help="queries at the end that the answer table reads")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/phases.json"))
    a = ap.parse_args()
    out = []
    for run in a.runs:
        if not (run / "feedback.jsonl").is_file() or not (run / "config.yaml").is_file():
            ap.error(f"{run}: not a lafite train run directory (needs config.yaml and feedback.jsonl)")
        res = analyse(run, a.span, a.last)
        print(table(res, a.last) + "\n")
        out.append(res)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"settings": {"span": a.span, "last": a.last}, "runs": out}, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
