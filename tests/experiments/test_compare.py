import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO, lafite

from lafite_core.config import ConfigError
from lafite_core.experiments.compare import load_compare
from lafite_core.experiments.fingerprint import (
    code_fingerprint,
    machine_fingerprint,
    machine_label,
    record_code,
    source_hash,
)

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


def compare(cfg, out, *extra):
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "compare", str(cfg), "--out", str(out), *extra],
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
    # the table says what every run was: steps, envs, evaluation episodes; wall time per run
    assert "seeds [0, 1]; 64 env steps per run on 2 envs; evaluation: 2 deterministic episodes per run" in table
    assert "| wall time / run |" in table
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


def test_report_summarises_the_finished_runs_and_touches_nothing(tmp_path):
    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml").replace("seeds: [0, 1]", "seeds: [0]"))
    out = tmp_path / "sweep"
    empty = subprocess.run(  # nothing finished yet: an error, not an empty summary
        [sys.executable, "-m", "lafite_core.cli", "compare", str(cfg), "--out", str(out), "--report"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert empty.returncode == 2 and "--report: no finished run of this config in" in empty.stderr
    assert not (out / "summary.json").exists()
    compare(cfg, out)
    running = out / "none" / "seed1"  # a run in progress: no eval.json yet
    running.mkdir(parents=True)
    (running / "metrics.csv").write_text("iteration,env_steps\n0,32\n")
    proc = compare(cfg, out, "--report", "--seeds", "0", "1")
    assert "--report: 2 run(s) of this config not finished, left out" in proc.stderr
    assert "--report: none seed 1: not trained yet" in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert {arm: [r["seed"] for r in s["runs"]] for arm, s in summary["arms"].items()} == {
        "none": [0],
        "rule_oracle": [0],
    }
    assert sorted(p.name for p in (out / "none").iterdir()) == ["seed0", "seed1"]  # nothing moved aside
    assert (running / "metrics.csv").read_text() == "iteration,env_steps\n0,32\n"


def test_report_reads_the_archived_run_where_out_holds_another_configs(tmp_path):
    # out/<arm>/seed0 finished with another config (an older horizon): a report must not count it
    # as this sweep's run, but read the archived run of this config (or leave the seed out)
    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml").replace("seeds: [0, 1]", "seeds: [0]"))
    out, archive = tmp_path / "sweep", tmp_path / "archive"
    compare(cfg, out, "--results", str(archive))
    stale = out / "none" / "seed0"
    (stale / "config.yaml").write_text((stale / "config.yaml").read_text().replace("horizon: 20", "horizon: 10"))
    ev = json.loads((stale / "eval.json").read_text())
    (stale / "eval.json").write_text(json.dumps({**ev, "mean_episode_length": 10.0}))
    archived = json.loads((archive / "none-s0" / "eval.json").read_text())["mean_episode_length"]
    proc = compare(cfg, out, "--report", "--results", str(archive))
    assert f"none seed 0: reported from {archive / 'none-s0'}" in proc.stderr
    runs = json.loads((out / "summary.json").read_text())["arms"]["none"]["runs"]
    assert [r["eval_length"] for r in runs] == [archived] != [10.0]
    assert json.loads((stale / "eval.json").read_text())["mean_episode_length"] == 10.0  # left alone
    proc = compare(cfg, out, "--report")  # no archive: that seed is not finished
    assert "--report: 1 run(s) of this config not finished, left out" in proc.stderr
    assert f"none seed 0: {stale} finished with another config: env.horizon is 10 there, 20 here" in proc.stderr
    assert "none" not in json.loads((out / "summary.json").read_text())["arms"]
    # a --set that matches no finished run leaves the summary alone and says why
    before = {f: (out / f).read_bytes() for f in ("summary.json", "summary.md")}
    proc = compare(cfg, out, "--report", "--set", "feedback.weight=0.5")
    assert "no run matches; " in proc.stderr and "feedback.weight is 1.0 there, 0.5 here" in proc.stderr
    assert {f: (out / f).read_bytes() for f in before} == before


def test_compare_clips_put_one_episode_per_arm_next_to_the_table(tmp_path):
    import imageio.v3 as iio

    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml").replace("seeds: [0, 1]", "seeds: [0]"))
    out = tmp_path / "sweep"
    compare(cfg, out, "--clips")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clips"] == {"none": "clips/none.gif", "rule_oracle": "clips/rule_oracle.gif"}
    for arm in ("none", "rule_oracle"):
        frames = iio.imread(out / "clips" / f"{arm}.gif", index=None)
        length = json.loads((out / arm / "seed0" / "eval.json").read_text())["per_episode"][0]["length"]
        assert frames.shape == (length + 1, 160, 160, 3)  # the first frame, then one per step
    table = (out / "summary.md").read_text()
    assert "| none | rule_oracle |" in table and "![rule_oracle](clips/rule_oracle.gif)" in table


def test_compare_results_archive_continues_a_sweep_elsewhere(tmp_path):
    """Archived small files stand in for finished runs on a machine without the run directories."""
    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml").replace("seeds: [0, 1]", "seeds: [0]"))
    archive = tmp_path / "results" / "tiny"
    compare(cfg, tmp_path / "first", "--results", str(archive))
    for arm in ("none", "rule_oracle"):
        kept = sorted(p.name for p in (archive / f"{arm}-s0").iterdir())
        assert kept == ["code.json", "config.yaml", "eval.json", "metrics.csv", "summary.json", "wall.json"]
    first = json.loads((tmp_path / "first" / "summary.json").read_text())
    source = code_fingerprint()["source"]  # the code this test runs is the code that trained
    assert {r["code"] for s in first["arms"].values() for r in s["runs"]} == {source}
    assert f"Code: {source} (every run)." in (tmp_path / "first" / "summary.md").read_text()
    # a new machine: no run directories, only the archive
    proc = compare(cfg, tmp_path / "second", "--results", str(archive))
    assert proc.stderr.count("reused") == 2 and "[1/" not in proc.stderr
    second = json.loads((tmp_path / "second" / "summary.json").read_text())
    assert second["arms"] == first["arms"]
    assert not list((tmp_path / "second").glob("*/seed0/model_*.pt"))  # nothing was trained
    # a run trained on another CPU type: the table says which machine trained which run
    here = machine_label(machine_fingerprint())
    assert json.loads((archive / "none-s0" / "code.json").read_text())["machines"] == [here]
    elsewhere = archive / "rule_oracle-s0" / "code.json"
    elsewhere.write_text(json.dumps({**json.loads(elsewhere.read_text()), "machines": ["Other CPU"]}))
    compare(cfg, tmp_path / "machines", "--results", str(archive))
    note = f"Runs of 2 machine types (the same seed gives another run on another CPU type): {here}: none s0; "
    assert note + "Other CPU: rule_oracle s0." in (tmp_path / "machines" / "summary.md").read_text()
    # a run archived before code.json existed is still reused, and the table says the code is mixed
    (archive / "none-s0" / "code.json").unlink()
    compare(cfg, tmp_path / "mixed", "--results", str(archive))
    note = "Runs of 2 code versions (a run is matched by its config, not its code): unrecorded: none s0; "
    assert note + f"{source}: rule_oracle s0." in (tmp_path / "mixed" / "summary.md").read_text()
    # a changed config is not passed off as the archived run
    cfg.write_text(cfg.read_text().replace("eval.episodes: 2", "eval.episodes: 3"))
    proc = compare(cfg, tmp_path / "third", "--results", str(archive))
    assert proc.stderr.count("trained with another config; not reused") == 2
    assert json.loads((tmp_path / "third" / "none" / "seed0" / "eval.json").read_text())["episodes"] == 3
    # the archive now holds the new config's run; the old one is kept beside it, not overwritten
    assert json.loads((archive / "none-s0" / "eval.json").read_text())["episodes"] == 3
    (old_run,) = archive.glob("none-s0.other-config-*")
    assert json.loads((old_run / "eval.json").read_text())["episodes"] == 2
    assert proc.stderr.count("held a run of another config; moved to") == 2
    # nor is a finished run directory of the old config: it is moved aside, the archive's new run used
    proc = compare(cfg, tmp_path / "first", "--results", str(archive))
    assert proc.stderr.count("finished earlier with another config, moved to") == 2
    assert json.loads((tmp_path / "first" / "none" / "seed0" / "eval.json").read_text())["episodes"] == 3
    assert len(list((tmp_path / "first" / "none").glob("seed0.other-config-*/eval.json"))) == 1


@pytest.mark.parametrize(
    "text,message",
    [
        ("arms: []", "arms: expected a list"),
        ("arms: [{name: a, set: {feedback.source: nope}}]", "feedback.source: unknown source 'nope'"),
        ("arms: [{name: a, set: {env.num_envs: 0}}]", "arms[0] 'a', seed 0: env.num_envs: must be >= 1"),
        ("base: nope.yaml\narms: [{name: a}]", "base: nope.yaml: no such config file (looked beside"),
        ("seeds: [a]\narms: [{name: a}]", "seeds: expected a list of integers"),
        ("arm: []", "arm: unknown key"),
        ("arms: [{name: a}, {name: a}]", "arms[1].name: 'a' is repeated"),
        ("seeds: [0]", "arms: expected a list of {name, set} mappings, received None"),
        ("arms: [{name: a, x: 1}]", "arms[0].x: unknown key; valid keys are ['name', 'set']"),
        ("arms: [{name: 3}]", "arms[0]: expected {name: ..., set: {...}}, received {'name': 3}"),
        ("set: 3\narms: [{name: a}]", "set: expected a mapping of KEY: VALUE overrides, received 3"),
        ("parallel: 0\narms: [{name: a}]", "parallel: expected an integer >= 1, received 0"),
        ("results: 3\narms: [{name: a}]", "results: expected a directory path, received 3"),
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
        assert spec.seeds == [0, 1, 2] and spec.arms[0].name == "none"


def test_an_archived_config_without_a_later_default_key_is_the_same_run():
    from lafite_core.config import config_from_dict, dump_config
    from lafite_core.experiments.compare import _same_config

    current = dump_config(config_from_dict({"task": "lift"}))
    older = yaml.safe_load(current)
    del older["feedback"]["check"], older["feedback"]["max_error_rate"]  # written before these keys existed
    assert _same_config(yaml.safe_dump(older), current)
    older["feedback"]["weight"] = 0.5
    assert not _same_config(yaml.safe_dump(older), current)
    older["feedback"]["retired_key"] = 1  # a key this version does not know: never passed off as the same
    assert not _same_config(yaml.safe_dump(older), current)
    # a baseline never reads the teacher's options
    base = yaml.safe_load(dump_config(config_from_dict({"feedback": {"source": "none", "options": {"move": 0.005}}})))
    now = dump_config(config_from_dict({"feedback": {"source": "none", "options": {"move": 0.02}}}))
    assert _same_config(yaml.safe_dump(base), now)
    oracle = dump_config(config_from_dict({"feedback": {"options": {"move": 0.02}}}))
    assert not _same_config(dump_config(config_from_dict({"feedback": {"options": {"move": 0.005}}})), oracle)
    # an off-policy learner's option left out is its default (an option added later, e.g. critic_anchor)
    sac = lambda **o: dump_config(config_from_dict({"train": {"learner": "sac", "options": o}}))  # noqa: E731
    assert _same_config(sac(), sac(critic_anchor=False, batch_size=256))
    assert not _same_config(sac(), sac(critic_anchor=True))
    # so is a feedback model's (random_share came after runs that were archived without it)
    model = lambda **o: dump_config(config_from_dict({"feedback": {"model": {"budget": 1000, **o}}}))  # noqa: E731
    assert _same_config(model(), model(random_share=0.0, members=5))
    assert not _same_config(model(), model(random_share=0.5))
    assert not _same_config(model(), model(hidden=32))


def test_set_and_seeds_apply_to_every_arm(tmp_path):
    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml"))
    out = tmp_path / "sweep"
    compare(cfg, out, "--seeds", "3", "--set", "eval.episodes=1", "--set", "feedback.weight=0.5")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [3]
    for arm in ("none", "rule_oracle"):
        run = yaml.safe_load((out / arm / "seed3" / "config.yaml").read_text())
        assert run["train"]["seed"] == 3 and run["eval"]["episodes"] == 1 and run["feedback"]["weight"] == 0.5
        assert json.loads((out / arm / "seed3" / "eval.json").read_text())["episodes"] == 1
    proc = lafite("compare", str(cfg), "--set", "eval.episodes=lots", timeout=120, expect=2)
    assert "eval.episodes: expected an integer, received 'lots'" in proc.stderr


def test_archive_run_commits_and_keeps_another_configs_run(tmp_path):
    """``--commit`` commits each archived run; an archived run of another config is moved aside
    and committed with it, so that neither machine nor history loses it."""
    from lafite_core.config import config_from_dict, dump_config
    from lafite_core.experiments.compare import archive_run

    def git(*args):
        out = subprocess.run(["git", *args], cwd=tmp_path, capture_output=True, text=True, check=True)
        return out.stdout

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")

    def finished(name, weight, success=None):
        run = tmp_path / "runs" / name
        run.mkdir(parents=True)
        (run / "config.yaml").write_text(dump_config(config_from_dict({"feedback": {"weight": weight}})))
        (run / "eval.json").write_text(json.dumps({"success_rate": success or weight / 2, "episodes": 2}))
        (run / "metrics.csv").write_text("env_steps\n512\n")
        return run

    results = tmp_path / "results" / "sweep"
    archive_run(results, "oracle", 0, finished("a", 1.0), commit=True)
    assert git("ls-files", "results").split() == [
        f"results/sweep/oracle-s0/{n}" for n in ("config.yaml", "eval.json", "metrics.csv", "summary.json")
    ]
    archive_run(results, "oracle", 0, finished("b", 1.0), commit=True)  # the same run again: nothing moves
    assert not list(results.glob("oracle-s0.*"))
    archive_run(results, "oracle", 0, finished("c", 0.5), commit=True)
    (aside,) = results.glob("oracle-s0.other-config-*")
    assert json.loads((aside / "eval.json").read_text())["success_rate"] == 0.5
    assert json.loads((results / "oracle-s0" / "eval.json").read_text())["success_rate"] == 0.25
    assert git("status", "--porcelain") == "?? runs/\n"  # both committed
    assert len(git("log", "--oneline").splitlines()) == 2  # the same run again changed nothing to commit
    assert f"results/sweep/{aside.name}/eval.json" in git("ls-files").split()
    # another run of the same config (trained again elsewhere): the archived one is kept beside it
    archive_run(results, "oracle", 0, finished("d", 0.5, success=0.9), commit=True)
    (replaced,) = results.glob("oracle-s0.replaced-*")
    assert json.loads((replaced / "eval.json").read_text())["success_rate"] == 0.25
    assert json.loads((results / "oracle-s0" / "eval.json").read_text())["success_rate"] == 0.9
    # another sweep committing into this repository at the same moment holds git's index lock: the
    # commit waits for it instead of leaving the run uncommitted
    import threading

    lock = tmp_path / ".git" / "index.lock"
    lock.write_text("")
    threading.Timer(1.0, lock.unlink).start()
    archive_run(tmp_path / "results" / "other", "oracle", 1, finished("e", 1.0), commit=True)
    assert not lock.exists() and "results/other/oracle-s1/eval.json" in git("ls-files").split()
    assert git("status", "--porcelain") == "?? runs/\n"


def test_the_source_hash_follows_the_code_not_where_it_is_installed(tmp_path):
    import shutil

    import lafite_core

    here = Path(lafite_core.__file__).parent
    a, b = tmp_path / "a" / "lafite_core", tmp_path / "b" / "lafite_core"
    for dst in (a, b):
        shutil.copytree(here, dst, ignore=shutil.ignore_patterns("__pycache__"))
    h = source_hash(a)
    assert h == source_hash(b) and len(h) == 12
    (b / "__pycache__").mkdir(exist_ok=True)
    (b / "__pycache__" / "x.py").write_text("a cache")
    (b / "config.cpython-311.pyc").write_bytes(b"compiled")
    (b / ".mypy_cache").mkdir()
    (b / ".mypy_cache" / "x.json").write_text("{}")
    assert source_hash(b) == h  # caches and compiled files are not code
    crlf = (b / "config.py").read_bytes().replace(b"\n", b"\r\n")
    (b / "config.py").write_bytes(crlf)
    assert source_hash(b) == h  # a Windows checkout of the same code
    (b / "config.py").write_text((a / "config.py").read_text() + "\n# one comment\n")
    assert source_hash(b) != h
    (a / "envs" / "a_task.xml").write_text("<mujoco/>")  # data files count
    assert source_hash(a) != h
    module = tmp_path / "one_module_plugin.py"
    module.write_text("X = 1\n")
    before = source_hash(module)
    module.write_text("X = 2\n")
    assert source_hash(module) != before


def test_the_fingerprint_finds_every_entry_point_plugin(tmp_path, monkeypatch):
    """Top-level, namespace and single-module plugins are hashed; one that is gone is "not found"."""
    from importlib.metadata import EntryPoint

    for portion, name in (("p1", "one"), ("p2", "two")):
        (tmp_path / portion / "acme" / name).mkdir(parents=True)
        (tmp_path / portion / "acme" / name / "__init__.py").write_text(f"NAME = {name!r}\n")
    (tmp_path / "p1" / "solo_plugin.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path / "p1"))
    monkeypatch.syspath_prepend(str(tmp_path / "p2"))
    eps = [
        EntryPoint("two", "acme.two:plugin", "lafite"),
        EntryPoint("solo", "solo_plugin", "lafite"),
        EntryPoint("gone", "no_such_pkg.sub", "lafite"),
    ]
    monkeypatch.setattr("importlib.metadata.entry_points", lambda group=None: [e for e in eps if e.group == group])
    fp = code_fingerprint()
    assert fp["packages"]["acme.two"] == source_hash(tmp_path / "p2" / "acme" / "two")
    assert fp["packages"]["solo_plugin"] == source_hash(tmp_path / "p1" / "solo_plugin.py")
    assert fp["packages"]["no_such_pkg.sub"] == "not found"
    (tmp_path / "p2" / "acme" / "two" / "__init__.py").write_text("NAME = 'changed'\n")
    assert code_fingerprint()["source"] != fp["source"]


def test_code_json_lists_each_attempt_and_never_stops_a_run(tmp_path, monkeypatch):
    record_code(tmp_path)
    first = json.loads((tmp_path / "code.json").read_text())
    assert first["attempts"] == [first["source"]] and first["source"] == code_fingerprint()["source"]
    assert first["machines"] == [machine_label(first["machine"])] and first["machine"] == machine_fingerprint()
    from importlib.metadata import version

    for lib in ("torch", "rsl-rl-lib", "stable-baselines3", "mujoco"):  # both learners' libraries
        assert first["versions"][lib] == version(lib), lib
    # resumed after a code change, on another CPU type: both attempts' code and machine are on record
    moved = {"source": "0123456789ab", "machine": {"cpu": "Other CPU"}}
    monkeypatch.setattr("lafite_core.experiments.fingerprint.code_fingerprint", lambda: dict(moved))
    record_code(tmp_path)
    second = json.loads((tmp_path / "code.json").read_text())
    assert second["attempts"] == [first["source"], "0123456789ab"]
    assert second["machines"] == [machine_label(first["machine"]), "Other CPU"]
    # a record from before machines were kept: its attempts' machines are unknown, not guessed
    (tmp_path / "code.json").write_text(json.dumps({"source": "a", "attempts": ["a"]}))
    record_code(tmp_path)
    assert json.loads((tmp_path / "code.json").read_text())["machines"] == [None, "Other CPU"]

    def broken():
        raise RuntimeError("no metadata")

    monkeypatch.setattr("lafite_core.experiments.fingerprint.code_fingerprint", broken)
    record_code(tmp_path)  # does not raise
    last = json.loads((tmp_path / "code.json").read_text())
    assert last["error"] == "RuntimeError: no metadata" and last["attempts"][-1] is None


def _tree(root):
    return sorted((str(p.relative_to(root)), p.read_text() if p.is_file() else None) for p in root.rglob("*"))


def test_the_plan_reads_only_and_carrying_it_out_says_each_action(tmp_path, capsys):
    """plan_runs decides from the disk without touching it; carry_out moves, restores and says so."""
    from lafite_core.config import dump_config, load_config
    from lafite_core.experiments.compare import carry_out, plan_runs
    from lafite_core.experiments.compare_spec import run_overrides

    cfg = tmp_path / "compare.yaml"
    cfg.write_text(TINY.format(base=REPO / "configs" / "lift_oracle.yaml"))
    spec = load_compare(cfg)
    out, archive = tmp_path / "sweep", tmp_path / "archive"
    text = {(a.name, s): dump_config(load_config(spec.base, run_overrides(a, s))) for a in spec.arms for s in (0, 1)}

    def run(where, arm, seed, *files, config=None):
        where.mkdir(parents=True)
        (where / "config.yaml").write_text(config or text[(arm, seed)])
        for name in files:
            (where / name).write_text("{}")

    run(out / "none" / "seed0", "none", 0, "eval.json")  # finished: reused
    run(out / "none" / "seed1", "none", 1, "metrics.csv")  # unfinished, no resume.pt: moved aside, trained
    other = text[("rule_oracle", 0)].replace("horizon: 20", "horizon: 10")
    run(out / "rule_oracle" / "seed0", "rule_oracle", 0, "eval.json", config=other)  # another config's
    run(archive / "rule_oracle-s0", "rule_oracle", 0, "eval.json")  # ... and the archive holds this one's
    run(out / "rule_oracle" / "seed1", "rule_oracle", 1, "resume.pt")  # interrupted: resumed
    before = _tree(tmp_path)
    plan = plan_runs(spec, out, archive)
    assert _tree(tmp_path) == before
    assert [(p.job.arm, p.job.seed, p.action, p.aside) for p in plan] == [
        ("none", 0, "reuse", None),
        ("none", 1, "train", "incomplete"),
        ("rule_oracle", 0, "restore", "other-config"),
        ("rule_oracle", 1, "resume", None),
    ]
    assert plan[2].source == archive / "rule_oracle-s0"
    report = plan_runs(spec, out, archive, touch=False)
    # a report moves nothing: it reads the archived run of this config instead of the other one here
    assert [(p.action, p.aside) for p in report] == [
        ("reuse", None),
        ("train", None),
        ("reported", None),
        ("resume", None),
    ]
    jobs = carry_out(plan, archive)
    assert [(j.arm, j.seed) for j in jobs] == [("none", 1), ("rule_oracle", 1)]
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "lafite compare: none seed 0: finished earlier, reused"
    assert err[1].startswith(
        f"lafite compare: none seed 1: unfinished run moved to {out / 'none' / 'seed1'}.incomplete-"
    )
    assert err[2].startswith("lafite compare: rule_oracle seed 0: finished earlier with another config, moved to ")
    assert err[3:] == [
        f"lafite compare: rule_oracle seed 0: finished earlier ({archive}), reused",
        "lafite compare: rule_oracle seed 1: interrupted earlier, resuming",
    ]
    assert not (out / "none" / "seed1").exists() and len(list((out / "none").glob("seed1.incomplete-*"))) == 1
    assert (out / "rule_oracle" / "seed0" / "config.yaml").read_text() == text[("rule_oracle", 0)]
    assert len(list((out / "rule_oracle").glob("seed0.other-config-*"))) == 1


def test_executors_by_name_and_progress_by_column_name(tmp_path):
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.executors import EXECUTORS, env_steps

    assert list(EXECUTORS) == ["local", "ray"]
    with pytest.raises(ConfigError, match=r"--executor: expected one of \['local', 'ray'\], received 'slurm'"):
        run_compare(tmp_path / "none.yaml", tmp_path / "out", executor="slurm")
    metrics = tmp_path / "metrics.csv"
    assert env_steps(metrics) is None  # not written yet
    metrics.write_text("env_steps,iteration\n")
    assert env_steps(metrics) is None
    metrics.write_text("iteration,queries,env_steps\n0,4,32\n1,4,64\n2,")  # a row half written
    assert env_steps(metrics) is None
    metrics.write_text("iteration,queries,env_steps\n0,4,32\n1,4,64\n")
    assert env_steps(metrics) == 64


def test_arms_may_differ_in_learner(tmp_path):
    """One sweep, PPO against SAC: the same teacher, task and envs; each run is its learner's own."""
    cfg = tmp_path / "compare.yaml"
    sac = "{learning_starts: 32, batch_size: 16, gradient_steps: 1, log_every: 32, checkpoint_every: 32}"
    cfg.write_text(
        f"base: {REPO / 'configs' / 'lift_oracle.yaml'}\nseeds: [0]\n"
        "set: {env.num_envs: 2, env.workers: 1, env.horizon: 20, train.total_steps: 64, eval.episodes: 1}\n"
        "arms:\n  - {name: ppo, set: {train.rsl_rl.num_steps_per_env: 16}}\n"
        f"  - {{name: sac, set: {{train.learner: sac, train.options: {sac}}}}}\n"
    )
    out = tmp_path / "sweep"
    compare(cfg, out)
    summary = json.loads((out / "summary.json").read_text())
    for arm, learner, ckpt in (("ppo", "ppo", "model_*.pt"), ("sac", "sac", "model_*.zip")):
        run = out / arm / "seed0"
        assert yaml.safe_load((run / "config.yaml").read_text())["train"]["learner"] == learner
        assert list(run.glob(ckpt)), f"{arm}: no {ckpt}"
        (r,) = summary["arms"][arm]["runs"]
        assert r["queries"] == 16 and r["eval_episodes"] == 1  # every 4th step of 2 envs x 32 steps
    assert "| ppo |" in (out / "summary.md").read_text() and "| sac |" in (out / "summary.md").read_text()
