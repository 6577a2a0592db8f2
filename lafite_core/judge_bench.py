"""``lafite judge-bench``: how well does a teacher judge, independently of RL?

A fixed, seeded set of transitions is collected on a task from scripted good behaviour,
perturbed behaviour and random behaviour (windows of ``k`` steps, so every phase appears),
labelled by the rule oracle, and saved (``transitions.jsonl``) so that any source can be scored
later on exactly the same questions. Each source is scored against the oracle: agreement,
confusion matrix (good / bad / neutral), abstain rate, per-phase agreement, latency p50/p95,
tokens and cost per query. Writes ``judge_bench.json``, ``judge_bench.md`` and ``judge_bench.png``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lafite_core.config import ConfigError, write_atomic
from lafite_core.feedback import read_jsonl
from lafite_core.tasks import TaskSpec
from lafite_core.values import Query, SceneState, Transition

LABELS = ("good", "bad", "neutral")
BEHAVIOURS = ("scripted", "perturbed", "random")


class ScriptedSolver:
    """Reach the task's object from above, close on it, carry it to the goal, release there."""

    def __init__(self, task: TaskSpec) -> None:
        self.task = task
        self.closing = 0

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
                delta = np.asarray(s.position(t.goal)) - np.asarray(s.position(t.carry))
                if t.release and np.linalg.norm(delta) < 0.02:
                    return np.array([0.0, 0.0, 0.0, -1.0])
                # slowly, so that the carrying phase spans several judged windows
                return np.append(np.clip(delta * 10.0, -1, 1) * 0.1, 1.0)
            return np.array([0.0, 0.0, 0.1, 1.0])
        if np.linalg.norm(g - r) < 0.012:
            self.closing = 1
            return np.array([0.0, 0.0, 0.0, 1.0])
        if np.linalg.norm(g[:2] - r[:2]) > 0.01:
            return np.append(to(r + np.array([0.0, 0.0, 0.04])), -1.0)
        return np.append(to(r), -1.0)


def collect(task: TaskSpec, episodes: int, seed: int, k: int = 4, horizon: int = 60) -> list[dict[str, Any]]:
    """Roll out scripted, perturbed and random behaviour; record every k-step window with its oracle label."""
    from lafite_core.describe import describe_transition
    from lafite_core.panda_env import PandaTaskEnv
    from lafite_rule_oracle import judge_transition

    env = PandaTaskEnv(task, horizon=horizon)
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    try:
        for ep in range(episodes):
            behaviour = BEHAVIOURS[ep % len(BEHAVIOURS)]
            solver = ScriptedSolver(task)
            _, info = env.reset(seed=seed + ep)
            scene = before = info["scene"]
            actions: list[list[float]] = []
            for step in range(horizon):
                a = solver(scene)
                if behaviour == "random" or (behaviour == "perturbed" and rng.random() < 0.4):
                    a = rng.uniform(-1, 1, 4)
                _, _, term, trunc, info = env.step(a.astype(np.float32))
                scene = info["scene"]
                actions.append([round(float(x), 3) for x in a])
                if (step + 1) % k == 0 or term or trunc:
                    tr = Transition(before, scene, tuple(tuple(x) for x in actions))
                    score, reason = judge_transition(task, tr)
                    rows.append(
                        {
                            "task": task.name,
                            "behaviour": behaviour,
                            "episode": ep,
                            "step": step + 1,
                            "phase": task.phase(before),
                            "oracle": score,
                            "reason": reason,
                            "scene_text": describe_transition(task, tr),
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


def _label(score: int) -> str:
    return {1: "good", -1: "bad", 0: "neutral"}[score]


def score_source(source: Any, rows: list[dict[str, Any]], batch: int = 16) -> dict[str, Any]:
    verdicts = []
    for i in range(0, len(rows), batch):
        chunk = rows[i : i + batch]
        queries = [
            Query(
                j,
                r["step"],
                r["task"],
                Transition(
                    SceneState.from_dict(r["before"]),
                    SceneState.from_dict(r["after"]),
                    tuple(tuple(a) for a in r["actions"]),
                ),
                r["scene_text"],
                r["phase"],
            )
            for j, r in enumerate(chunk)
        ]
        verdicts.extend(source.judge(queries))
    confusion = {o: {v: 0 for v in LABELS} for o in LABELS}
    per_phase: dict[str, list[int]] = {}
    for r, v in zip(rows, verdicts):
        score = v.score if v is not None else 0
        confusion[_label(r["oracle"])][_label(score)] += 1
        per_phase.setdefault(r["phase"], []).append(int(score == r["oracle"]))
    lat = [v.latency_s for v in verdicts if v is not None]
    n = len(rows)
    agree = sum(confusion[o][o] for o in LABELS)
    tokens = sum((v.info.get("prompt_tokens", 0) + v.info.get("completion_tokens", 0)) for v in verdicts if v)
    return {
        "queries": n,
        "agreement": agree / n if n else None,
        "abstain_rate": sum(confusion[o]["neutral"] for o in LABELS) / n if n else None,
        "errors": sum(1 for v in verdicts if v is not None and v.error),
        "confusion": confusion,
        "per_phase_agreement": {p: float(np.mean(x)) for p, x in sorted(per_phase.items())},
        "latency_p50_s": float(np.percentile(lat, 50)) if lat else None,
        "latency_p95_s": float(np.percentile(lat, 95)) if lat else None,
        "tokens_per_query": tokens / n if n else 0.0,
        "cost_per_query_usd": sum(v.info.get("cost_usd", 0.0) for v in verdicts if v) / n if n else 0.0,
    }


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
    episodes: int = 6,
    seed: int = 0,
    transitions: str | None = None,
    limit: int | None = None,
) -> dict[str, Any]:
    from lafite_core.config import config_from_dict
    from lafite_core.training import make_source, resolve

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup = resolve(config_from_dict({"task": task_name, "feedback": {"source": "none"}}))
    if transitions:
        rows = read_jsonl(transitions)
        if rows and rows[0]["task"] != task_name:
            raise ConfigError(f"--transitions {transitions}: recorded on task {rows[0]['task']!r}, not {task_name!r}")
    else:
        rows = collect(setup.task, episodes, seed)
        write_atomic(out / "transitions.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    if limit:
        rows = rows[:limit]
    results: dict[str, Any] = {
        "task": task_name,
        "transitions": len(rows),
        "oracle_labels": {lab: sum(_label(r["oracle"]) == lab for r in rows) for lab in LABELS},
        "phases": sorted({r["phase"] for r in rows}),
        "sources": {},
    }
    for spec in specs:
        label, name, options = parse_source_spec(spec)
        cfg = config_from_dict({"task": task_name, "feedback": {"source": name, "options": options}})
        source = make_source(resolve(cfg, setup.pm), str(out))
        try:
            results["sources"][label] = {"source": name, **score_source(source, rows)}
        finally:
            if source is not None:
                source.close()
    lines = [
        f"{task_name}: {len(rows)} transitions (oracle labels {results['oracle_labels']})",
        "",
        "| source | agreement | abstain | errors | "
        + " | ".join(f"{p}" for p in results["phases"])
        + " | latency p50 / p95 | tokens / query | cost / query |",
        "|---|---|---|---|" + "---|" * len(results["phases"]) + "---|---|---|",
    ]
    for label, r in results["sources"].items():
        phases = " | ".join(f"{r['per_phase_agreement'].get(p, float('nan')):.0%}" for p in results["phases"])
        lat = f"{r['latency_p50_s']:.3f} / {r['latency_p95_s']:.3f} s" if r["latency_p50_s"] is not None else "-"
        lines.append(
            f"| {label} | {r['agreement']:.1%} | {r['abstain_rate']:.1%} | {r['errors']} | {phases} | {lat} "
            f"| {r['tokens_per_query']:.0f} | ${r['cost_per_query_usd']:.5f} |"
        )
    table = "\n".join(lines) + "\n"
    write_atomic(out / "judge_bench.json", json.dumps(results, indent=2))
    write_atomic(out / "judge_bench.md", table)
    _plot(results, out / "judge_bench.png")
    print(table)
    return results


def _plot(results: dict[str, Any], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(results["sources"])
    fig, ax = plt.subplots(figsize=(max(4, 1.4 * len(labels)), 3.2))
    ax.bar(labels, [results["sources"][s]["agreement"] for s in labels], color=[f"C{i}" for i in range(len(labels))])
    ax.set_ylim(0, 1)
    ax.set_ylabel("agreement with the oracle")
    ax.set_title(f"judge-bench: {results['task']}, {results['transitions']} transitions")
    fig.tight_layout()
    tmp = png.with_name(f".{png.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, png)
