"""lafite compare --executor ray on a real two-worker-node Ray cluster on this machine (no mocks)."""

import csv
import json
import os
import threading
import time
from pathlib import Path

import pytest
from conftest import lafite

from lafite_core.experiments.compare import run_compare

try:
    import ray
    from ray.cluster_utils import Cluster
except ImportError:
    if os.environ.get("LAFITE_REQUIRE_RAY"):  # CI installs the extra: a missing Ray is a failure there
        raise
    pytest.skip('Ray is an extra: pip install "lafite[ray]"', allow_module_level=True)

REPO = Path(__file__).resolve().parents[2]

SWEEP = """
base: {base}
seeds: {seeds}
set:
  env.num_envs: 2
  env.workers: 1
  env.horizon: 20
  train.total_steps: {steps}
  train.rsl_rl.num_steps_per_env: 32
  train.rsl_rl.save_interval: 1000
  eval.episodes: 2
arms:
{arms}
"""
ARMS = "  - {name: none, set: {feedback.source: none}}\n  - {name: rule_oracle, set: {feedback.source: rule_oracle}}"


def sweep(tmp_path, seeds="[0, 1]", steps=64, arms=ARMS, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(SWEEP.format(base=REPO / "configs" / "lift_oracle.yaml", seeds=seeds, steps=steps, arms=arms))
    return path


@pytest.fixture(scope="module")
def cluster():
    """A head that runs no tasks (the driver's node) and two worker nodes of 2 CPUs each."""
    c = Cluster(initialize_head=True, connect=True, head_node_args={"num_cpus": 0})
    workers = [c.add_node(num_cpus=2), c.add_node(num_cpus=2)]
    c.wait_for_nodes()
    yield c, workers
    ray.shutdown()
    c.shutdown()


def runs(summary):
    return {
        (arm, r["seed"]): (r["eval_success"], r["queries"]) for arm, s in summary["arms"].items() for r in s["runs"]
    }


def test_ray_sweep_equals_the_local_one(cluster, tmp_path):
    cfg = sweep(tmp_path)
    local = run_compare(cfg, tmp_path / "local")
    remote = run_compare(cfg, tmp_path / "ray", executor="ray", ray_options={"cpus_per_run": 2})
    assert runs(remote) == runs(local) and len(runs(local)) == 4
    assert runs(local)[("rule_oracle", 0)][1] == 16  # 2 envs x 32 steps / k=4: the teacher really ran
    for arm in ("none", "rule_oracle"):
        for seed in (0, 1):
            placed = json.loads((tmp_path / "ray" / arm / f"seed{seed}" / "ray.json").read_text())
            assert placed["attempts"] == 1 and placed["storage"] == "shared"
    assert remote["retried"] == []
    for f in ("summary.json", "summary.md", "compare.png"):
        assert (tmp_path / "ray" / f).stat().st_size > 0


def test_the_cli_connects_to_a_cluster_by_address(cluster, tmp_path):
    c, _ = cluster
    cfg = sweep(tmp_path, seeds="[0]", arms="  - {name: rule_oracle, set: {feedback.source: rule_oracle}}")
    args = ["compare", str(cfg), "--out", str(tmp_path / "cli"), "--executor", "ray", "--address", c.address]
    proc = lafite(*args, "--seeds", "4", "--set", "eval.episodes=1")
    assert "lafite compare [ray]: 1 finished, 0 to go, 0 retried, 0 failed" in proc.stderr
    run = tmp_path / "cli" / "rule_oracle" / "seed4"
    assert json.loads((run / "eval.json").read_text())["episodes"] == 1
    assert json.loads((run / "ray.json").read_text())["node"] in {n.node_id for n in cluster[1]}
    bad = lafite("compare", str(cfg), "--cpus-per-run", "2", timeout=120, expect=2)
    assert "--address, --cpus-per-run and --storage need --executor ray" in bad.stderr
    # a run no node can hold (2 env workers + the learner = 3 CPUs, nodes of 2) stops before it is submitted
    big = lafite(*args, "--seeds", "5", "--set", "env.workers=2", "--out", str(tmp_path / "big"), timeout=120, expect=2)
    assert (
        "each run asks Ray for 3 CPUs (env.workers + 1" in big.stderr and "the largest of the cluster's" in big.stderr
    )
    assert "has 2; pass --cpus-per-run 2" in big.stderr and "Traceback" not in big.stderr


def test_driver_only_storage_brings_every_file_back(cluster, tmp_path):
    cfg = sweep(tmp_path, seeds="[0]", arms="  - {name: rule_oracle, set: {feedback.source: rule_oracle}}")
    run_compare(cfg, tmp_path / "ray", executor="ray", ray_options={"storage": "driver", "checkpoints": True})
    run = tmp_path / "ray" / "rule_oracle" / "seed0"
    small = ("config.yaml", "metrics.csv", "feedback.jsonl", "eval.json", "wall.json", "code.json", "curves.png")
    for f in (*small, "resume.pt"):
        assert (run / f).stat().st_size > 0, f
    assert list(run.glob("model_*.pt")) and json.loads((run / "ray.json").read_text())["storage"] == "driver"
    # without --checkpoints, only the small files come back; a run interrupted here before (which a
    # task does not continue: it trains from the start elsewhere) is moved aside, never overwritten
    here = tmp_path / "small" / "rule_oracle" / "seed0"
    here.mkdir(parents=True)
    (here / "config.yaml").write_text((run / "config.yaml").read_text())
    (here / "resume.pt").write_bytes(b"an interrupted run's checkpoint")
    (here / "feedback.jsonl").write_text('{"paid": "answers"}\n')
    run_compare(cfg, tmp_path / "small", executor="ray", ray_options={"storage": "driver"})
    assert not list(here.glob("*.pt")) and (here / "eval.json").is_file()
    (before,) = here.parent.glob("seed0.before-ray-*")
    assert (before / "feedback.jsonl").read_text() == '{"paid": "answers"}\n' and (before / "resume.pt").is_file()


def test_a_run_whose_node_dies_is_retried_and_resumes(cluster, tmp_path):
    c, workers = cluster
    cfg = sweep(
        tmp_path, seeds="[0]", steps=64 * 60, arms="  - {name: rule_oracle, set: {feedback.source: rule_oracle}}"
    )
    out = tmp_path / "ray"
    result = {}
    driver = threading.Thread(
        target=lambda: result.update(run_compare(cfg, out, executor="ray", ray_options={"max_retries": 2})),
        daemon=True,
    )
    driver.start()
    run = out / "rule_oracle" / "seed0"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:  # wait for a few finished iterations, then kill the node under it
        if (run / "metrics.csv").is_file() and len((run / "metrics.csv").read_text().splitlines()) > 4:
            break
        time.sleep(0.2)
    node = json.loads((run / "ray_attempts.jsonl").read_text().splitlines()[0])["node"]
    victim = next(w for w in workers if w.node_id == node)
    c.remove_node(victim)
    workers.remove(victim)
    driver.join(timeout=600)
    assert result, "the sweep did not finish"
    iterations = [int(r["iteration"]) for r in csv.DictReader(open(run / "metrics.csv"))]
    assert iterations == list(range(60))  # resumed from resume.pt: every iteration once
    placed = json.loads((run / "ray.json").read_text())
    assert placed["attempts"] == 2 and placed["nodes"][0] == node != placed["nodes"][1]
    assert result["retried"] == ["rule_oracle seed 0 (2 attempts)"]
    assert "Retried after a lost node: rule_oracle seed 0" in (out / "summary.md").read_text()
