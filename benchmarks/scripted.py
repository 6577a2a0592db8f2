"""Do the rule oracle's rules pay a real solution? Scripted solutions on real physics, judged.

    python benchmarks/scripted.py [--tasks stack nut_assembly_square pick_place_can] [--seeds 0 1 2 3 4]

Per task and seed, a scripted policy solves the task, through the same feedback loop as
training (``every_k`` k = 4, the anchored reference). Each query is judged twice: by the
oracle, and by the oracle on the straight line (the scene's ``clearance_z`` removed, the rule
before Stack and NutAssemblySquare got it). Prints a table (solved, verdicts per phase, bad
verdicts, the steps each episode took; for the nut, the yaw the action cannot correct and the
slack it leaves) and writes ``benchmarks/results/scripted.{md,json}``.

The policies: Stack and PickPlaceCan use ``lafite judge-bench``'s
:class:`~lafite_core.experiments.judge_bench.ScriptedSolver`. NutAssemblySquare uses
:class:`NutSolver` below: down onto the handle, close, up to ``clearance_z``, the nut's centre
across over the peg, down it, release. Its pinch on the 2 cm handle does not hold on every
seed, and it cannot turn the nut (the arm's action has no yaw), so it does not solve every
seed: the table says which.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from lafite_core.envs.scenes import CLEARANCE

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("stack", "nut_assembly_square", "pick_place_can")
PEG, HOLE = 0.032, 0.0455
"""Metres: the square peg's side and the square nut's hole (robosuite's NutAssemblySquare)."""
YAW_SEEDS = 200
"""Reset seeds over which the nut's yaw and the slack it leaves are counted."""


def nut_slack(env: Any) -> tuple[float, float]:
    """The nut's yaw off the peg's square after a reset (degrees, 0-45) and the slack (m) per side.

    The arm's 4-D action cannot turn the nut; the peg turned by θ inside the hole is
    ``PEG * (cos θ + sin θ)`` wide, which leaves ``(HOLE - width) / 2`` on each side.
    """
    rs = env._env
    nut = rs.nuts[rs.nut_id]
    rot = rs.sim.data.body_xmat[rs.obj_body_id[nut.name]].reshape(3, 3)
    yaw = math.degrees(math.atan2(rot[1, 0], rot[0, 0])) % 90
    off = min(yaw, 90 - yaw)
    rad = math.radians(off)
    return off, (HOLE - PEG * (math.cos(rad) + math.sin(rad))) / 2


class NutSolver:
    """NutAssemblySquare: over the handle, down, close, up over the peg, the nut across, down the peg, open.

    At full speed wherever it can (proportional gain :data:`GAIN`, clipped to the action's range):
    the fastest solution we have, so that its length says how long an episode must be.
    """

    GAIN = 25.0

    def __init__(self) -> None:
        self.stage, self.n = "above", 0

    def _to(self, delta: Any, grip: float) -> np.ndarray:
        return np.append(np.clip(np.asarray(delta) * self.GAIN, -1, 1), grip)

    def __call__(self, s: Any) -> np.ndarray:
        g, h, nut, goal = (np.asarray(s.position(k)) for k in ("gripper", "nut_handle", "nut", "goal"))
        clear = s.measures[CLEARANCE]
        self.n += 1
        if self.stage == "above":  # 3 cm over the handle, within 4 mm of its axis
            if np.linalg.norm(g[:2] - h[:2]) > 0.004 or self.n < 3:
                return self._to(h + [0, 0, 0.03] - g, -1.0)
            self.stage, self.n = "down", 0
        if self.stage == "down":  # until the fingertips stop on the table
            if g[2] > h[2] + 0.006 and self.n < 20:
                return self._to(h + [0, 0, -0.02] - g, -1.0)
            self.stage, self.n = "close", 0
        if self.stage == "close":
            if self.n < 6:
                return np.array([0.0, 0.0, 0.0, 1.0])
            self.stage, self.n = "lift", 0
        off = goal[:2] - nut[:2]
        if self.stage == "lift":
            if nut[2] < clear - 0.03:
                return np.array([0.0, 0.0, 1.0, 1.0])
            self.stage, self.n = "across", 0
        if self.stage == "across":  # the nut's centre (not the handle) over the peg
            if np.linalg.norm(off) > 0.003 and self.n < 60:
                return self._to(np.append(off, clear - nut[2]), 1.0)
            self.stage, self.n = "lower", 0
        if self.stage == "lower":
            if nut[2] > goal[2] + 0.005 and self.n < 40:
                return np.append(np.clip(off * self.GAIN, -1, 1), [-1.0, 1.0])
            self.stage, self.n = "release", 0
        return np.array([0.0, 0.0, 0.0, -1.0])


def policy(task: Any) -> Any:
    from lafite_core.experiments.judge_bench import ScriptedSolver, solver_options

    if task.name == "nut_assembly_square":
        return NutSolver()
    return ScriptedSolver(task, **solver_options(task)[0])


def episode(env: Any, seed: int) -> dict[str, Any]:
    """One scripted episode through a real feedback loop; every query judged both ways."""
    from lafite_core.feedback.describe import describe_transition
    from lafite_core.feedback.loop import FeedbackLoop
    from lafite_core.feedback.schedulers import EveryK
    from lafite_core.feedback.sources import FeedbackSource
    from lafite_core.values import Transition
    from lafite_rule_oracle import RuleOracle, judge_transition

    task = env.task
    seen: list[tuple[str, int, int]] = []

    class Both(FeedbackSource):
        name = "both"

        def __init__(self) -> None:
            self.oracle = RuleOracle(task)

        def judge(self, queries: list) -> list:
            out = self.oracle.judge(queries)
            for q, v in zip(queries, out):
                tr = q.transition
                flat = Transition(replace(tr.before, measures={}), replace(tr.after, measures={}), tr.actions)
                seen.append((q.phase, v.score, judge_transition(task, flat)[0]))
            return out

    loop = FeedbackLoop(task, source=Both(), scheduler=EveryK(1, 4), describe=describe_transition, num_envs=1)
    _, info = env.reset(seed=seed)
    yaw = nut_slack(env) if task.name == "nut_assembly_square" else None
    scene, solver, solved, steps = info["scene"], policy(task), False, 0
    loop.start([scene])
    for step in range(env.horizon):
        action = np.asarray(solver(scene), dtype=np.float32)
        _, r, term, trunc, info = env.step(action)
        scene = info["scene"]
        loop.process(step, action[None], np.array([r]), [scene], np.array([term or trunc]), [scene])
        solved |= bool(term)
        steps = step + 1
        if term or trunc:
            break
    phases = list(dict.fromkeys(p for p, _, _ in seen))
    count = {p: Counter(s for q, s, _ in seen if q == p) for p in phases}
    straight = {p: Counter(s for q, _, s in seen if q == p) for p in phases}
    return {
        "seed": seed,
        "solved": solved,
        "steps": steps,
        **({} if yaw is None else {"nut_yaw_deg": round(yaw[0], 1), "slack_mm": round(yaw[1] * 1000, 2)}),
        "queries": len(seen),
        "verdicts": {p: {str(k): c[k] for k in (1, 0, -1)} for p, c in count.items()},
        "straight_line": {p: {str(k): c[k] for k in (1, 0, -1)} for p, c in straight.items()},
        "bad": sum(1 for _, s, _ in seen if s < 0),
        "bad_straight_line": sum(1 for _, _, s in seen if s < 0),
    }


def _cell(c: dict[str, int]) -> str:
    return f"{c['1']}/{c['0']}/{c['-1']}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    a = ap.parse_args()
    from lafite_core.envs.panda_env import PandaTaskEnv

    rows = []
    for name in a.tasks:
        env = PandaTaskEnv(name)  # the task's own horizon, as in training
        try:
            rows += [{"task": name, "horizon": env.horizon, **episode(env, seed)} for seed in a.seeds]
        finally:
            env.close()
    lines = [
        "Scripted solutions judged by the rule oracle (every_k k=4, anchored reference); verdicts good/neutral/bad",
        "",
        "| task | seed | solved (steps of the episode's limit) | queries | transport: oracle "
        "| transport: straight line | bad verdicts: oracle | bad: straight line |",
        "|---|---|---|---|---|---|---|---|",
    ]
    none = {"1": 0, "0": 0, "-1": 0}
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['seed']} | {'yes' if r['solved'] else 'no'} ({r['steps']} of {r['horizon']}) "
            f"| {r['queries']} "
            f"| {_cell(r['verdicts'].get('transport', none))} | {_cell(r['straight_line'].get('transport', none))} "
            f"| {r['bad']} | {r['bad_straight_line']} |"
        )
    slack = {}
    if "nut_assembly_square" in a.tasks:
        env = PandaTaskEnv("nut_assembly_square", horizon=1)
        try:
            mm = []
            for seed in range(YAW_SEEDS):
                env.reset(seed=seed)
                mm.append(nut_slack(env)[1] * 1000)
        finally:
            env.close()
        slack = {f">={t}mm": float(np.mean(np.array(mm) >= t)) for t in (1, 2, 3, 4)}
        nuts = [r for r in rows if "slack_mm" in r]
        lines += [
            "",
            "The nut's yaw off the peg's square and the slack per side it leaves (the action cannot turn it): "
            + ", ".join(f"seed {r['seed']} {r['nut_yaw_deg']}° {r['slack_mm']} mm" for r in nuts)
            + f". Over reset seeds 0-{YAW_SEEDS - 1} the slack is at least "
            + " / ".join(f"{t} mm in {slack[f'>={t}mm']:.0%}" for t in (1, 2, 3, 4))
            + " of episodes.",
        ]
    text = "\n".join(lines) + "\n"
    print(text)
    res = Path(a.results)
    res.mkdir(parents=True, exist_ok=True)
    (res / "scripted.md").write_text(text)
    (res / "scripted.json").write_text(json.dumps({"episodes": rows, "nut_slack_share": slack}, indent=2))
    print(f"wrote {res / 'scripted.json'} and {res / 'scripted.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
