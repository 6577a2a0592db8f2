"""Env-steps/s of bare vectorised stepping, of PPO training without a teacher, and with the oracle.

    python benchmarks/throughput.py [--num-envs 32] [--workers 2] [--steps 16384]

Prints a table and writes benchmarks/out/throughput.json. Targets (issue 2): training without a
teacher >= 90% of bare stepping; the oracle's overhead under 5%.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def bare(num_envs: int, workers: int, steps: int) -> float:
    from lafite_core.vector_env import PandaVectorEnv

    venv = PandaVectorEnv({"task": "lift"}, num_envs, workers)
    rng = np.random.default_rng(0)
    try:
        venv.reset(seed=0)
        for _ in range(5):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        n = steps // num_envs
        t0 = time.perf_counter()
        for _ in range(n):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        return n * num_envs / (time.perf_counter() - t0)
    finally:
        venv.close()


def training(source: str, num_envs: int, workers: int, steps: int) -> float:
    import csv

    from lafite_core.config import config_from_dict
    from lafite_core.training import train

    cfg = config_from_dict(
        {
            "env": {"num_envs": num_envs, "workers": workers},
            "feedback": {"source": source},
            "train": {"total_steps": steps},
            "eval": {"episodes": 0},
        }
    )
    with tempfile.TemporaryDirectory() as d:
        train(cfg, d, progress=False, evaluate_after=False)
        rows = list(csv.DictReader(open(Path(d) / "metrics.csv")))
    # skip the first iteration (worker warm-up); rate = steps / (collect + update) time
    rates = [float(r["steps_per_s"]) for r in rows[1:]] or [float(rows[0]["steps_per_s"])]
    return len(rates) / sum(1 / r for r in rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=16384)
    ap.add_argument("--out", default="benchmarks/out/throughput.json")
    a = ap.parse_args()
    res = {
        "bare_steps_per_s": bare(a.num_envs, a.workers, a.steps),
        "train_none_steps_per_s": training("none", a.num_envs, a.workers, a.steps),
        "train_oracle_steps_per_s": training("rule_oracle", a.num_envs, a.workers, a.steps),
    }
    res["train_none_vs_bare"] = res["train_none_steps_per_s"] / res["bare_steps_per_s"]
    res["oracle_overhead"] = 1 - res["train_oracle_steps_per_s"] / res["train_none_steps_per_s"]
    res["settings"] = vars(a)
    print(f"{'measurement':<34}{'env-steps/s':>12}")
    for k in ("bare_steps_per_s", "train_none_steps_per_s", "train_oracle_steps_per_s"):
        print(f"{k:<34}{res[k]:>12.0f}")
    print(f"{'training without teacher / bare':<34}{res['train_none_vs_bare']:>12.1%}")
    print(f"{'oracle overhead':<34}{res['oracle_overhead']:>12.1%}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
