"""Third-party plugins, installed like outside packages: a scaffolded one and the example package."""

import json
import os
import subprocess
import sys

import pytest
from conftest import REPO, sets

from lafite_core.feedback.loop import read_jsonl

TINY = [
    "env.num_envs=2",
    "env.workers=1",
    "env.horizon=20",
    "train.total_steps=64",
    "train.rsl_rl.num_steps_per_env=16",
    "eval.episodes=1",
]


def pip_install(package, target):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(package),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )


def run(args, site, cwd=None, check=True):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(args, capture_output=True, text=True, env=env, cwd=cwd, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc


def lafite(args, site):
    return run([sys.executable, "-m", "lafite_core.cli", *args], site, cwd=REPO)


def test_scaffolded_plugin_installs_lists_tests_and_teaches(tmp_path):
    proc = run(
        [sys.executable, "-m", "lafite_core.cli", "new-plugin", "closer_teacher", "--dir", str(tmp_path)], tmp_path
    )
    pkg = tmp_path / "lafite-plugin-closer-teacher"
    assert "wrote" in proc.stdout and (pkg / "pyproject.toml").is_file() and (pkg / "README.md").is_file()
    site = tmp_path / "site"
    pip_install(pkg, site)
    run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(pkg / "tests")], site, cwd=tmp_path)
    report = json.loads(lafite(["plugins", "--json"], site).stdout)
    row = [p for p in report["plugins"] if p["name"] == "closer_teacher"][0]
    assert row["status"] == "active" and row["registers"] == {"sources": ["closer_teacher"]}
    out = tmp_path / "run"
    lafite(
        [
            "train",
            "configs/lift_oracle.yaml",
            *sets(TINY),
            "--set",
            "feedback.source=closer_teacher",
            "--no-progress",
            "--out",
            str(out),
        ],
        site,
    )
    rows = read_jsonl(out / "feedback.jsonl")
    assert len(rows) == 16 and {r["source"] for r in rows} == {"closer_teacher"}  # 2 envs x 32 steps / k=4
    assert {r["score"] for r in rows} <= {1, -1}


def test_example_majority_plugin(tmp_path):
    site = tmp_path / "site"
    pip_install(REPO / "examples" / "lafite-plugin-majority", site)
    run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            str(REPO / "examples" / "lafite-plugin-majority" / "tests"),
        ],
        site,
        cwd=tmp_path,
    )
    assert "majority_vote" in lafite(["plugins"], site).stdout
    out = tmp_path / "run"
    members = "{members: [rule_oracle, {source: rule_oracle, options: {move: 0.02}}, {source: rule_oracle}]}"
    lafite(
        [
            "train",
            "configs/lift_oracle.yaml",
            *sets(TINY),
            "--set",
            "feedback.source=majority_vote",
            "--set",
            f"feedback.options={members}",
            "--no-progress",
            "--out",
            str(out),
        ],
        site,
    )
    rows = read_jsonl(out / "feedback.jsonl")
    assert rows and {r["source"] for r in rows} == {"majority_vote"}
    for r in rows:
        votes = list(r["info"]["votes"].values())
        assert len(votes) == 3 and votes[0] == votes[2]  # the two identical oracles agree ...
        assert r["score"] == votes[0]  # ... so they are always the majority


def test_example_task_plugin(tmp_path):
    """A task from an outside package: listed, a gym id, an env by name, judged by the oracle, trained."""
    pkg = REPO / "examples" / "lafite-plugin-task"
    site = tmp_path / "site"
    pip_install(pkg, site)
    run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(pkg / "tests")], site, cwd=tmp_path)
    report = json.loads(lafite(["plugins", "--json"], site).stdout)
    row = [p for p in report["plugins"] if p["name"] == "nut_round"][0]
    assert row["status"] == "active" and row["registers"] == {"tasks": ["nut_assembly_round"]}
    assert "nut_assembly_round" in report["tasks"]
    # gymnasium alone, in a fresh process: the "module:id" form imports the plugin, which registers its id
    make = (
        "import gymnasium as gym, numpy as np\n"
        "env = gym.make('lafite_plugin_task:nut_round/PandaNutAssemblyRound-v0', horizon=200)\n"
        "env.reset(seed=0)\n"
        "for i in range(100):\n"
        "    _, _, term, trunc, info = env.step(np.zeros(4, np.float32))\n"
        "print(env.spec.max_episode_steps, i + 1, trunc, term, sorted(info['scene'].objects))\n"
    )
    out = run([sys.executable, "-c", make], site, cwd=tmp_path).stdout.split()
    assert out[:4] == ["100", "100", "True", "False"]  # gym's TimeLimit truncates at max_episode_steps
    out_dir = tmp_path / "run"
    lafite(
        [
            "train",
            "configs/lift_oracle.yaml",
            *sets(["env.num_envs=2", "env.workers=1", "env.horizon=50", "train.total_steps=256"]),
            *sets(["train.rsl_rl.num_steps_per_env=32", "eval.episodes=2", "task=nut_assembly_round"]),
            "--no-progress",
            "--out",
            str(out_dir),
        ],
        site,
    )
    result = json.loads((out_dir / "eval.json").read_text())
    assert result["task"] == "nut_assembly_round" and result["episodes"] == 2 and result["train_env_steps"] == 256
    rows = read_jsonl(out_dir / "feedback.jsonl")
    assert rows and {r["source"] for r in rows} == {"rule_oracle"} and {r["error"] for r in rows} == {None}
    assert all("round peg" in r["scene_text"] for r in rows)  # the task's own description


@pytest.mark.parametrize("name,message", [("Bad-Name", "use lower-case letters"), ("class", "use lower-case")])
def test_new_plugin_rejects_bad_names(tmp_path, name, message):
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "new-plugin", name, "--dir", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and message in proc.stderr


def test_new_plugin_refuses_to_overwrite(tmp_path):
    from lafite_core.scaffold import new_plugin

    new_plugin("twice", "tool", tmp_path)
    with pytest.raises(ValueError, match="already exists"):
        new_plugin("twice", "tool", tmp_path)
