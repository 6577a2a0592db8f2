"""Behaviour is pinned: two tiny seeded runs (the rule oracle; an LLM teacher over loopback HTTP)
must reproduce the committed ``tests/golden/<run>/`` files: ``metrics.csv`` (timing columns left
out), ``feedback.jsonl`` (latencies left out) and ``eval.json``.

Refactors of the training loop, the feedback loop or the LLM client run under this test. A change
that is *meant* to change behaviour regenerates the files (``LAFITE_UPDATE_GOLDEN=1 pytest
tests/training/test_golden.py``) and says why in its commit.

Floating-point results can differ in the last bits between CPUs (numba compiles the physics kernel
for the host; torch picks SIMD kernels at run time). The files record the machine they were made
on; on that machine type the comparison is exact, elsewhere numbers must agree to within 2e-3
(records round positions to 0.01 mm and actions to 0.001) and everything else exactly.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

from openai_server import FakeOpenAI

from lafite_core.config import config_from_dict
from lafite_core.experiments.fingerprint import machine_fingerprint
from lafite_core.feedback.loop import read_jsonl
from lafite_core.training.train import train

GOLDEN = Path(__file__).parents[1] / "golden"
TIMING = {"steps_per_s", "wall_s", "collect_s", "learn_s", "mean_latency_s", "model_train_s", "model_predict_s"}
BASE = {
    "env": {"num_envs": 2, "workers": 1, "horizon": 12},
    "train": {"seed": 3, "total_steps": 64, "rsl_rl": {"num_steps_per_env": 16, "save_interval": 1}},
    "eval": {"episodes": 2},
}


def machine() -> dict[str, str]:
    """The machine type the golden files were made on (the CPU decides the last bits)."""
    import mujoco
    import numba
    import numpy
    import torch

    m = machine_fingerprint()
    versions = (
        f"torch {torch.__version__}, numpy {numpy.__version__}, mujoco {mujoco.__version__}, numba {numba.__version__}"
    )
    return {"cpu": m["cpu"], "machine": m["arch"], "versions": versions}


def outputs(run: Path, server: str = "") -> dict:
    """The run's behaviour, with the test server's URL (a random port) written as ``<server>``."""
    if server:
        got = outputs(run)
        return json.loads(json.dumps(got).replace(server, "<server>"))
    metrics = [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(open(run / "metrics.csv"))]
    feedback = [{k: v for k, v in r.items() if k != "latency_s"} for r in read_jsonl(run / "feedback.jsonl")]
    return {"metrics": metrics, "feedback": feedback, "eval": json.loads((run / "eval.json").read_text())}


def _num(x):
    if isinstance(x, bool):
        return None
    if isinstance(x, (int, float)):
        return float(x)
    if isinstance(x, str):
        try:
            return float(x) if x.strip() not in ("", "nan") else None
        except ValueError:
            return None
    return None


def close(a, b, path="") -> str | None:
    """Where ``a`` and ``b`` differ by more than the cross-machine tolerance (``None``: they agree)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f"{path}: keys {sorted(a)} != {sorted(b)}"
        return next((d for k in a if (d := close(a[k], b[k], f"{path}.{k}"))), None)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} items != {len(b)}"
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := close(x, y, f"{path}[{i}]"))), None)
    x, y = _num(a), _num(b)
    if x is not None and y is not None:
        return None if math.isclose(x, y, rel_tol=1e-3, abs_tol=2e-3) else f"{path}: {a!r} != {b!r}"
    return None if a == b else f"{path}: {a!r} != {b!r}"


def check(name: str, run: Path, server: str = "") -> None:
    got = outputs(run, server)
    where = GOLDEN / name
    if os.environ.get("LAFITE_UPDATE_GOLDEN"):
        where.mkdir(parents=True, exist_ok=True)
        (where / "outputs.json").write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        (where / "machine.json").write_text(json.dumps(machine(), indent=1) + "\n")
        return
    want = json.loads((where / "outputs.json").read_text())
    same_machine = json.loads((where / "machine.json").read_text()) == machine()
    if same_machine:
        for part in ("metrics", "feedback", "eval"):
            assert got[part] == want[part], f"{name} {part} changed: {close(got[part], want[part], part) or 'exactly'}"
    else:
        diff = close(got, want, name)
        assert diff is None, f"{name} changed beyond the cross-machine tolerance: {diff}"
    assert got["feedback"], "the golden run asked no question"


def test_oracle_run_is_unchanged(tmp_path):
    cfg = config_from_dict({**BASE, "feedback": {"source": "rule_oracle"}})
    train(cfg, tmp_path / "run", progress=False)
    check("oracle", tmp_path / "run")


def test_llm_run_is_unchanged(tmp_path):
    server = FakeOpenAI(default=("reply", "good move"), models=["judge"])
    try:
        options = {"base_url": server.base_url, "tools": "text", "examples": 2}
        cfg = config_from_dict({**BASE, "feedback": {"source": "llm_openai", "options": options}})
        train(cfg, tmp_path / "run", progress=False)
    finally:
        server.close()
    check("llm_openai", tmp_path / "run", server.base_url)
    run = outputs(tmp_path / "run")
    assert all(r["info"]["prompt_tokens"] == 100 for r in run["feedback"] if not r["info"].get("cache_hits"))
