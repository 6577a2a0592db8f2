import json
import subprocess
import sys

import pytest
from conftest import REPO

from lafite_core.compare import load_compare
from lafite_core.config import ConfigError

TINY = """
base: {base}
seeds: [0, 1]
set:
  env.num_envs: 2
  env.workers: 1
  env.horizon: 20
  train.total_steps: 64
  train.rsl_rl.num_steps_per_env: 16
  eval.episodes: 2
arms:
  - {{name: none, set: {{feedback.source: none}}}}
  - {{name: rule_oracle, set: {{feedback.source: rule_oracle}}}}
"""


def compare(cfg, out):
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "compare", str(cfg), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_compare_two_arms_two_seeds_and_resume(tmp_path):
    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml"))
    out = tmp_path / "sweep"
    compare(cfg, out)
    summary = json.loads((out / "summary.json").read_text())
    table = (out / "summary.md").read_text()
    assert (out / "compare.png").stat().st_size > 10_000
    for arm in ("none", "rule_oracle"):
        runs = summary["arms"][arm]["runs"]
        assert [r["seed"] for r in runs] == [0, 1]
        for r in runs:
            ev = json.loads((out / arm / f"seed{r['seed']}" / "eval.json").read_text())
            assert r["eval_success"] == ev["success_rate"] and r["eval_length"] == ev["mean_episode_length"]
            assert ev["train_seed"] == r["seed"]
        assert f"| {arm} |" in table
    assert summary["arms"]["none"]["queries_mean"] == 0
    assert summary["arms"]["rule_oracle"]["queries_mean"] == 16  # 2 envs x 32 steps / k=4
    # identical setups: the teacher is the only difference
    a = (out / "none" / "seed0" / "config.yaml").read_text()
    b = (out / "rule_oracle" / "seed0" / "config.yaml").read_text()
    assert [line for line in a.splitlines() if "source" not in line] == [
        line for line in b.splitlines() if "source" not in line
    ]
    mtime = (out / "none" / "seed1" / "eval.json").stat().st_mtime
    proc = compare(cfg, out)
    assert proc.stderr.count("finished earlier, reused") == 4
    assert (out / "none" / "seed1" / "eval.json").stat().st_mtime == mtime


@pytest.mark.parametrize(
    "text,message",
    [
        ("arms: []", "arms: expected a list"),
        ("arms: [{name: a, set: {feedback.source: nope}}]", "feedback.source: unknown source 'nope'"),
        ("arms: [{name: a, set: {env.num_envs: 0}}]", "env.num_envs: must be >= 1"),
        ("seeds: [a]\narms: [{name: a}]", "seeds: expected a list of integers"),
        ("arm: []", "arm: unknown key"),
        ("arms: [{name: a}, {name: a}]", "arms[1].name: 'a' is repeated"),
    ],
)
def test_compare_config_errors(tmp_path, text, message):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_compare(p)


def test_shipped_compare_configs_validate():
    for name in ("compare_lift", "compare_lift_llm"):
        spec = load_compare(REPO / "configs" / f"{name}.yaml")
        assert spec["seeds"] == [0, 1, 2] and spec["arms"][0]["name"] == "none"
