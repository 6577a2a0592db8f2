"""``lafite judge-bench``: how well does a teacher judge, independently of RL?

A fixed, seeded set of transitions is collected on a task from scripted good behaviour,
perturbed behaviour and random behaviour (windows of ``k`` steps, so every phase appears),
labelled by the rule oracle, and saved (``transitions.jsonl``) so that any source can be scored
later on exactly the same questions. Each source is scored against the oracle's decisive labels:
accuracy on the queries it answered (errors and abstentions never count as agreement), coverage
(the fraction it answered), errors, per phase; a coverage-accuracy curve over ``min_margin`` for
confidence-scored sources (``verdict: logprobs``); the confusion matrix, latency, tokens and cost.
Writes ``judge_bench.json``, ``judge_bench.md`` and ``judge_bench.png`` (the table and the plot:
:mod:`lafite_core.experiments.judge_bench_report`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lafite_core.config import ConfigError, write_atomic
from lafite_core.envs.scenes import CLEARANCE
from lafite_core.envs.tasks import TaskSpec
from lafite_core.experiments.judge_bench_report import (
    expected_success,
    plot_coverage_accuracy,
    report,
    tolerance_curve,
)
from lafite_core.feedback.loop import read_jsonl
from lafite_core.values import Query, SceneState, Transition

__all__ = [
    "BEHAVIOURS",
    "LABELS",
    "MARGINS",
    "SOLVER_OPTIONS",
    "ScriptedSolver",
    "collect",
    "coverage_accuracy",
    "expected_success",
    "parse_source_spec",
    "report",
    "run_judge_bench",
    "score_source",
    "solver_options",
    "tolerance_curve",
]

LABELS = ("good", "bad", "neutral")
BEHAVIOURS = ("scripted", "perturbed", "random", "reversed")
"""How an episode of the set moves: the scripted solution; it with 40% of its steps random; random;
it with a third of its k-step windows moving backwards (bad moves of every phase: backing away from
the object, leaving it, lowering it or carrying it away from the goal)."""
REVERSED = 1 / 3
"""The share of windows a ``reversed`` episode plays backwards."""


SOLVER_OPTIONS: dict[str, dict[str, float]] = {
    # the can is 8 cm tall: hovering 4 cm above its centre put the fingers on its rim (it tipped
    # over); its grasp holds with the grip site up to ~4.5 cm above the centre; 60 steps are too
    # few for its 0.7 m carry (a brisk scripted solution takes 72-108 steps)
    "pick_place_can": {"hover": 0.09, "close_at": 0.02, "carry_speed": 1.0, "horizon": 150},
    # at a tenth of full speed the carry over cubeB (up 5 cm, across, down) does not fit in 150
    # steps; at full speed it takes ~80
    "stack": {"carry_speed": 1.0, "horizon": 120},
}
"""Per-task settings of :class:`ScriptedSolver` and of :func:`collect`'s episode length."""


class ScriptedSolver:
    """Reach the task's object from above, close on it, carry it to the goal, release there.

    ``hover``: metres above the object's centre to line up at before going down; ``close_at``:
    distance to its centre at which to close; ``carry_speed``: fraction of full speed while
    carrying. Where the scene reports a ``clearance_z``, the object is lifted to it first (and,
    for a goal below it, carried across at that height and lowered onto the goal from above).
    """

    def __init__(self, task: TaskSpec, hover: float = 0.04, close_at: float = 0.012, carry_speed: float = 0.1) -> None:
        self.task = task
        self.closing = 0
        self.hover, self.close_at, self.carry_speed = hover, close_at, carry_speed

    def __call__(self, s: SceneState) -> np.ndarray:
        t = self.task
        g = np.asarray(s.position("gripper"))
        r = np.asarray(s.position(t.reach))

        def to(p: np.ndarray) -> np.ndarray:
            return np.clip((p - g) * 10.0, -1, 1)

        if t.goal_measure is not None:  # door: reach the handle, then pull it toward the robot
            if np.linalg.norm(g - r) > t.near:
                return np.append(to(r), -1.0)
            return np.append(to(r + np.array([0.05, 0.05, 0.0])), 1.0)
        if s.grasped or self.closing:
            self.closing += 1
            if self.closing < 6:
                return np.array([0.0, 0.0, 0.0, 1.0])
            if t.carry and t.goal:
                carried = np.asarray(s.position(t.carry))
                delta = np.asarray(s.position(t.goal)) - carried
                if t.release and np.linalg.norm(delta) < 0.02:
                    return np.array([0.0, 0.0, 0.0, -1.0])
                clearance = s.measures.get(CLEARANCE)
                goal_below = clearance is not None and s.position(t.goal)[2] < clearance
                if goal_below and np.linalg.norm(delta[:2]) > 0.005:  # over the obstacle, then down onto it
                    up = clearance - carried[2]
                    delta = np.array([0.0, 0.0, up]) if up > 0.01 else np.append(delta[:2], up)
                elif clearance is not None and carried[2] < clearance - 0.02:  # up over the walls first
                    delta = np.array([0.0, 0.0, clearance - carried[2]])
                # slowly (carry_speed), so that the carrying phase spans several judged windows
                return np.append(np.clip(delta * 10.0, -1, 1) * self.carry_speed, 1.0)
            return np.array([0.0, 0.0, 0.1, 1.0])
        if np.linalg.norm(g - r) < self.close_at:
            self.closing = 1
            return np.array([0.0, 0.0, 0.0, 1.0])
        if np.linalg.norm(g[:2] - r[:2]) > 0.01:
            return np.append(to(r + np.array([0.0, 0.0, self.hover])), -1.0)
        return np.append(to(r), -1.0)


def solver_options(task: TaskSpec) -> tuple[dict[str, float], int]:
    """The task's :class:`ScriptedSolver` keyword arguments and episode length (default 60).

    From :data:`SOLVER_OPTIONS`.
    """
    options = dict(SOLVER_OPTIONS.get(task.name, {}))
    return options, int(options.pop("horizon", 60))


def collect(task: TaskSpec, episodes: int, seed: int, k: int = 4, horizon: int | None = None) -> list[dict[str, Any]]:
    """Roll out scripted, perturbed and random behaviour; record every k-step window (unlabelled: :func:`label`).

    ``horizon``: steps per episode (default 60, or the task's in :data:`SOLVER_OPTIONS`).
    """
    from lafite_core.envs.panda_env import PandaTaskEnv

    options, default = solver_options(task)
    horizon = default if horizon is None else horizon
    env = PandaTaskEnv(task, horizon=horizon)
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    try:
        for ep in range(episodes):
            behaviour = BEHAVIOURS[ep % len(BEHAVIOURS)]
            solver = ScriptedSolver(task, **options)
            _, info = env.reset(seed=seed + ep)
            scene = before = info["scene"]
            actions: list[list[float]] = []
            backwards = False
            for step in range(horizon):
                a = solver(scene)
                if step % k == 0:
                    backwards = behaviour == "reversed" and rng.random() < REVERSED
                if behaviour == "random" or (behaviour == "perturbed" and rng.random() < 0.4):
                    a = rng.uniform(-1, 1, 4)
                elif backwards:
                    a = np.concatenate([-a[:3], a[3:]])  # the motion backwards, the gripper as scripted
                _, _, term, trunc, info = env.step(a.astype(np.float32))
                scene = info["scene"]
                actions.append([round(float(x), 3) for x in a])
                if (step + 1) % k == 0 or term or trunc:
                    rows.append(
                        {
                            "task": task.name,
                            "behaviour": behaviour,
                            "episode": ep,
                            "step": step + 1,
                            "phase": task.phase(before),
                            "before": before.to_dict(),
                            "after": scene.to_dict(),
                            "actions": actions,
                        }
                    )
                    before, actions = scene, []
                if term or trunc:
                    break
    finally:
        env.close()
    return rows


DECISIVE = 240
"""Decisive transitions of the default set: enough that a teacher with 10% mistakes and one with 20%
have 95% intervals that do not overlap (~0.90 +- 0.04 against ~0.80 +- 0.05)."""
NEUTRAL = 60
"""The oracle's neutral transitions kept beside them (how often a teacher signs what the oracle would not)."""
EPISODES = 100
"""Episodes collected for the default set, from which the balanced set is drawn."""


def balance(rows: list[dict[str, Any]], decisive: int, neutral: int, seed: int) -> list[dict[str, Any]]:
    """At most ``decisive`` decisive rows, spread evenly over (phase, verdict) cells (a cell with too
    few gives its share to the others), and ``neutral`` neutral ones; drawn with ``seed``, in
    collection order. ``decisive`` 0 keeps every row.

    Example:
        >>> rows = [{"phase": p, "oracle": o} for p in ("a", "b") for o in (1, 1, 1, -1, 0)]
        >>> [(r["phase"], r["oracle"]) for r in balance(rows, 4, 1, 0)]
        [('a', 1), ('a', -1), ('b', 1), ('b', -1), ('b', 0)]
    """
    if decisive <= 0:
        return rows
    rng = np.random.default_rng(seed)
    cells: dict[tuple[str, int], list[int]] = {}
    for i, r in enumerate(rows):
        if r["oracle"] != 0:
            cells.setdefault((r["phase"], r["oracle"]), []).append(i)
    pools = {c: list(rng.permutation(ix)) for c, ix in sorted(cells.items())}
    chosen: list[int] = []
    while len(chosen) < decisive and any(pools.values()):
        for c in pools:  # one from each cell in turn: an even spread, whatever is left
            if pools[c] and len(chosen) < decisive:
                chosen.append(int(pools[c].pop()))
    neutrals = [i for i, r in enumerate(rows) if r["oracle"] == 0]
    chosen += [int(i) for i in rng.permutation(neutrals)[:neutral]]
    return [rows[i] for i in sorted(chosen)]


def _query(i: int, r: dict[str, Any]) -> Query:
    tr = Transition(
        SceneState.from_dict(r["before"]), SceneState.from_dict(r["after"]), tuple(tuple(a) for a in r["actions"])
    )
    return Query(i, r["step"], r["task"], tr, r.get("scene_text", ""), r["phase"])


def label(
    task: TaskSpec, rows: list[dict[str, Any]], oracle: Any, describe: Callable[[TaskSpec, Transition], str]
) -> list[dict[str, Any]]:
    """``rows`` with today's scene text (``describe``: the ``describe_scene`` hook) and today's oracle
    label (``oracle``: the registered ``rule_oracle`` source): ``scene_text``, ``oracle``, ``reason``.

    A saved set is labelled again when it is loaded, so every source is scored on the questions and
    against the labels of the code that runs now.
    """
    out = []
    for i, r in enumerate(rows):
        tr = _query(i, r).transition
        q = Query(i, r["step"], r["task"], tr, describe(task, tr), task.phase(tr.before))
        v = oracle.judge([q])[0]
        reason = v.text.partition(" (")[2].removesuffix(")") or v.text
        out.append({**r, "phase": q.phase, "oracle": v.score, "reason": reason, "scene_text": q.scene_text})
    return out


def _label(score: int) -> str:
    return {1: "good", -1: "bad", 0: "neutral"}[score]


def score_source(source: Any, rows: list[dict[str, Any]], batch: int = 16) -> dict[str, Any]:
    verdicts = []
    for i in range(0, len(rows), batch):
        verdicts.extend(source.judge([_query(j, r) for j, r in enumerate(rows[i : i + batch])]))
    confusion = {o: {v: 0 for v in LABELS} for o in LABELS}
    for r, v in zip(rows, verdicts):
        confusion[_label(r["oracle"])][_label(v.score if v is not None else 0)] += 1
    lat = [v.latency_s for v in verdicts if v is not None]
    n = len(rows)
    tokens = sum((v.info.get("prompt_tokens", 0) + v.info.get("completion_tokens", 0)) for v in verdicts if v)
    decisive = [(r, v) for r, v in zip(rows, verdicts) if r["oracle"] != 0]
    phases = sorted({r["phase"] for r in rows})
    own = _point([(r, v.score if _answered(v) else 0) for r, v in decisive], phases)
    return {
        "queries": n,
        # agreement on what the teacher answered: an error or an abstention never counts as agreeing
        "accuracy": own["accuracy"],
        "accuracy_ci95": own["accuracy_ci95"],
        "answered": own["answered"],
        "balanced_accuracy": own["balanced_accuracy"],
        "coverage": own["coverage"],
        "errors": sum(1 for v in verdicts if v is not None and v.error),
        "abstain_rate": sum(1 for v in verdicts if not _answered(v)) / n if n else None,
        "signed_on_neutral": _rate([_answered(v) for r, v in zip(rows, verdicts) if r["oracle"] == 0]),
        "confusion": confusion,
        "per_phase": own["per_phase"],
        "curve": coverage_accuracy(decisive, phases),
        "latency_p50_s": float(np.percentile(lat, 50)) if lat else None,
        "latency_p95_s": float(np.percentile(lat, 95)) if lat else None,
        "tokens_per_query": tokens / n if n else 0.0,
        "cost_per_query_usd": sum(v.info.get("cost_usd", 0.0) for v in verdicts if v) / n if n else 0.0,
    }


def _answered(v: Any) -> bool:
    return v is not None and v.error is None and v.score != 0


def _rate(xs: list[bool]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _point(signed: list[tuple[dict[str, Any], int]], phases: list[str]) -> dict[str, Any]:
    """Coverage (nonzero signs / all) and accuracy (signs equal to the oracle's / nonzero), overall and per phase."""

    def stats(sel: list[tuple[dict[str, Any], int]]) -> dict[str, Any]:
        answered = [(r, s) for r, s in sel if s != 0]
        good, bad = (_rate([s == r["oracle"] for r, s in answered if r["oracle"] == lab]) for lab in (1, -1))
        agree = sum(s == r["oracle"] for r, s in answered)
        return {
            "coverage": len(answered) / len(sel) if sel else None,
            "accuracy": _rate([s == r["oracle"] for r, s in answered]),
            "answered": len(answered),
            "accuracy_ci95": wilson(agree, len(answered)),
            # mean of the accuracies on good and on bad moves: 50% for a teacher that always says one thing
            "balanced_accuracy": None if good is None or bad is None else (good + bad) / 2,
        }

    return {**stats(signed), "per_phase": {p: stats([(r, s) for r, s in signed if r["phase"] == p]) for p in phases}}


def wilson(k: int, n: int, z: float = 1.96) -> list[float] | None:
    """The Wilson score interval of ``k`` successes in ``n`` (95% by default); ``None`` for ``n`` = 0.

    Example:
        >>> [round(x, 3) for x in wilson(216, 240)]
        [0.856, 0.931]
    """
    if n == 0:
        return None
    p, z2 = k / n, z * z
    centre, half = (p + z2 / (2 * n)) / (1 + z2 / n), z * (p * (1 - p) / n + z2 / (4 * n * n)) ** 0.5 / (1 + z2 / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


MARGINS = tuple(round(m, 2) for m in np.arange(0.0, 1.0, 0.05))


def coverage_accuracy(decisive: list[tuple[dict[str, Any], Any]], phases: list[str]) -> list[dict[str, Any]]:
    """Coverage and accuracy on the oracle's decisive labels as the abstention threshold rises.

    For verdicts with a confidence (``info["margin"]``, from ``verdict: logprobs``), each
    ``min_margin`` in :data:`MARGINS` keeps the answers whose ``|margin|`` exceeds it and takes
    their sign; other sources give one point, at the coverage they chose themselves.
    """
    scored = [v is not None and v.error is None and "margin" in v.info for _, v in decisive]
    if not decisive or sum(scored) < len(decisive) / 2:
        return [{"min_margin": None, **_point([(r, v.score if _answered(v) else 0) for r, v in decisive], phases)}]
    curve = []
    for m in MARGINS:
        signed = []
        for (r, v), ok in zip(decisive, scored):
            margin = v.info["margin"] if ok else 0.0
            signed.append((r, (1 if margin > 0 else -1) if abs(margin) > m else 0))
        curve.append({"min_margin": m, **_point(signed, phases)})
    return curve


def parse_source_spec(spec: str) -> tuple[str, str, dict[str, Any]]:
    """``[LABEL=]NAME[ YAML-options]``, e.g. ``noisy=rule_oracle {mistake: 0.2}``."""
    label, _, rest = spec.partition("=") if "=" in spec.split(" ", 1)[0] else ("", "", spec)
    name, _, raw = rest.strip().partition(" ")
    try:
        options = yaml.safe_load(raw) if raw.strip() else {}
    except yaml.YAMLError:
        raise ConfigError(f"--source {spec!r}: the options after the name are not valid YAML") from None
    if not isinstance(options, dict):
        raise ConfigError(f"--source {spec!r}: options must be a mapping such as {{mistake: 0.2}}")
    return label or name, name, options


def run_judge_bench(
    task_name: str,
    specs: list[str],
    out: str | os.PathLike[str],
    episodes: int = EPISODES,
    seed: int = 0,
    transitions: str | None = None,
    limit: int | None = None,
    tolerance: str | None = None,
    decisive: int = DECISIVE,
    neutral: int = NEUTRAL,
) -> dict[str, Any]:
    """Score every ``--source`` spec on the saved (or freshly collected) transitions; with
    ``tolerance`` (a ``teachers.json``), also the evaluation success each teacher's accuracy
    implies on that error-tolerance curve. A freshly collected set is balanced (:func:`balance`:
    ``decisive`` and ``neutral`` transitions); a saved one is used whole."""
    from lafite_core.config import config_from_dict
    from lafite_core.training.train import make_source, resolve

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup = resolve(config_from_dict({"task": task_name, "feedback": {"source": "none"}}))
    if "rule_oracle" not in setup.registry.sources:
        raise ConfigError("judge-bench labels its transitions with the rule_oracle source, which is not registered")
    if transitions:
        rows = read_jsonl(transitions)
        if rows and rows[0]["task"] != task_name:
            raise ConfigError(f"--transitions {transitions}: recorded on task {rows[0]['task']!r}, not {task_name!r}")
    else:
        rows = collect(setup.task, episodes, seed)
    if limit:
        rows = rows[:limit]
    oracle = setup.registry.sources["rule_oracle"](setup.task, {}, None)
    rows = label(setup.task, rows, oracle, lambda task, tr: setup.pm.hook.describe_scene(task=task, transition=tr))
    if not transitions:
        rows = balance(rows, decisive, neutral, seed)
        write_atomic(out / "transitions.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    results: dict[str, Any] = {
        "task": task_name,
        "transitions": len(rows),
        "oracle_labels": {lab: sum(_label(r["oracle"]) == lab for r in rows) for lab in LABELS},
        "phases": sorted({r["phase"] for r in rows}),
        "sources": {},
    }
    for spec in specs:
        name_shown, name, options = parse_source_spec(spec)
        cfg = config_from_dict({"task": task_name, "feedback": {"source": name, "options": options}})
        source = make_source(resolve(cfg, setup.pm), str(out))
        try:
            results["sources"][name_shown] = {"source": name, **score_source(source, rows)}
        finally:
            if source is not None:
                source.close()
    curve = tolerance_curve(tolerance) if tolerance else []
    if curve:
        results["tolerance_curve"] = curve
        for r in results["sources"].values():
            r["expected_success"] = expected_success(r["accuracy"], curve) if r["accuracy"] is not None else None
    table = report(results)
    write_atomic(out / "judge_bench.json", json.dumps(results, indent=2))
    write_atomic(out / "judge_bench.md", table)
    plot_coverage_accuracy(results, out / "judge_bench.png")
    print(table)
    return results
