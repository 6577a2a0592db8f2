"""Durable runs: kill -9 then --resume, SIGINT, a killed env worker, torn logs, one-line config errors."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import lafite, sets

from lafite_core.config import ConfigError, load_config
from lafite_core.feedback.loop import read_jsonl
from lafite_core.training.resume import RESUME_FILE, trim_to_checkpoint
from lafite_core.training.train import check_run_config

# 2 envs x 8 steps = 16 env steps per iteration
SMALL = ["env.num_envs=2", "train.rsl_rl.num_steps_per_env=8", "eval.episodes=2", "env.horizon=40"]


def start_train(out: Path, total_steps: int, extra: list[str] = (), group: bool = False) -> subprocess.Popen:  # type: ignore[assignment]
    """``group``: the run in a process group of its own (its workers too), as a shell job or a cluster job has."""
    args = ["train", "configs/lift_oracle.yaml", "--out", str(out), "--no-progress"]
    args += sets([*SMALL, f"train.total_steps={total_steps}", *extra])
    return subprocess.Popen(
        [sys.executable, "-m", "lafite_core.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=group,
    )


def wait_rows(out: Path, rows: int, proc: subprocess.Popen, timeout: float = 240) -> None:
    """Wait until metrics.csv has ``rows`` data rows (the run is mid-way)."""
    t0 = time.time()
    path = out / "metrics.csv"
    while time.time() - t0 < timeout:
        if path.exists() and len(path.read_text().splitlines()) - 1 >= rows:
            return
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        time.sleep(0.2)
    raise AssertionError(f"no {rows} metrics rows after {timeout} s")


def metrics(out: Path) -> list[dict[str, str]]:
    with open(out / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def assert_complete(out: Path, iterations: int, steps_per_iter: int = 16) -> None:
    rows = metrics(out)
    assert [int(r["iteration"]) for r in rows] == list(range(iterations))
    assert int(rows[-1]["env_steps"]) == iterations * steps_per_iter
    records = read_jsonl(out / "feedback.jsonl")
    keys = [(r["step"], r["env"]) for r in records]
    assert len(keys) == len(set(keys)), "a query logged twice"
    assert max(r["step"] for r in records) < iterations * steps_per_iter // 2
    assert sum(int(r["queries"]) for r in rows) == len(records)
    assert json.loads((out / "eval.json").read_text())["episodes"] == 2


def test_kill9_mid_run_then_resume_gives_every_iteration_once(tmp_path):
    """With a feedback model: its answers, weights and budget survive in resume.pt."""
    out = tmp_path / "run"
    proc = start_train(out, 16 * 12, ["feedback.model={budget: 30, warmup: 4, retrain_every: 4, steps: 20}"])
    wait_rows(out, 4, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    done_before = len(metrics(out))
    assert 4 <= done_before < 12
    proc = lafite("train", "--out", str(out), "--resume", "--no-progress")
    assert "eval success" in proc.stderr
    assert_complete(out, 12)
    # resume.pt of the last iteration is a loadable rsl-rl checkpoint
    import torch

    state = torch.load(out / RESUME_FILE, weights_only=False)
    assert state["iter"] == 11 and state["infos"]["lafite"]["vector_steps"] == 12 * 8
    # the budget was spent once, across the kill: every question answered is in feedback.jsonl
    last = metrics(out)[-1]
    assert int(last["model_questions"]) == int(last["model_answers"]) == 30 == len(read_jsonl(out / "feedback.jsonl"))
    assert len(state["infos"]["lafite"]["model"]["y"]) == 30


def test_a_run_killed_in_its_first_iteration_resumes_too(tmp_path):
    import torch

    out = tmp_path / "run"
    proc = start_train(out, 16 * 6)
    deadline = time.monotonic() + 300
    while not (out / RESUME_FILE).is_file():  # written before the first rollout
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    state = torch.load(out / RESUME_FILE, weights_only=False)
    finished = len(metrics(out)) if (out / "metrics.csv").is_file() else 0
    # -1: the checkpoint of the untrained policy (a kill between a metrics row and its checkpoint
    # leaves the row ahead of resume.pt, which --resume moves aside)
    assert state["iter"] in (finished - 1, finished - 2) and (finished > 0 or state["iter"] == -1)
    proc = lafite("train", "--out", str(out), "--resume", "--no-progress")
    assert "eval success" in proc.stderr
    assert_complete(out, 6)


def interrupt(out: Path, sig: int, iterations: int, after_rows: int, group: bool = False) -> tuple[int, str]:
    """Start a run of ``iterations``, send ``sig`` once it has ``after_rows`` rows (``group``: to its
    whole process group, workers included, as `timeout`, `kill -- -PGID` and scancel do); (exit code, stderr)."""
    proc = start_train(out, 16 * iterations, group=group)
    try:
        wait_rows(out, after_rows, proc)
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if group:  # nothing of the group outlives a failed test
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in err, err
    return proc.returncode, err


def test_sigint_stops_cleanly_with_a_resumable_checkpoint(tmp_path):
    out = tmp_path / "run"
    code, err = interrupt(out, signal.SIGINT, 10, 2)
    assert code == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("lafite: interrupted by SIGINT after iteration ")
    assert f"resume with: lafite train --out {out} --resume" in last
    stopped_at = len(metrics(out))
    assert stopped_at < 10 and (out / RESUME_FILE).is_file() and not (out / "eval.json").exists()
    # the resumed run may train longer than planned: only train.total_steps may change
    lafite("train", "--out", str(out), "--resume", "--no-progress", "--set", f"train.total_steps={16 * 11}")
    assert_complete(out, 11)
    # the run says its new length; the old config is kept beside it
    assert load_config(out / "config.yaml").train.total_steps == 16 * 11
    assert load_config(out / f"config.{16 * 10}.yaml").train.total_steps == 16 * 10


def test_sigterm_to_the_process_group_exits_143_without_losing_a_worker(tmp_path):
    # the workers get the SIGTERM too: they leave stopping to the main process, which must not
    # take them for crashed ones and start new workers while it stops
    code, err = interrupt(tmp_path / "run", signal.SIGTERM, 40, 1, group=True)
    assert code == 143, err
    assert "interrupted by SIGTERM" in err and "--resume" in err
    assert "crashed" not in err, err


def test_a_vector_env_left_open_does_not_hold_up_the_interpreters_exit():
    # its workers ignore SIGTERM, so multiprocessing's own exit hook alone (terminate, join) would wait forever
    code = (
        "from lafite_core.envs.tasks import BUILTIN_TASKS; from lafite_core.envs.vector_env import PandaVectorEnv; "
        "v = PandaVectorEnv({'task': BUILTIN_TASKS['lift'], 'horizon': 5}, num_envs=2, workers=2); "
        "v.reset(seed=0); print(*v.worker_pids)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    pids = [int(p) for p in proc.stdout.split()]
    assert len(pids) == 2 and not any(Path(f"/proc/{p}").exists() for p in pids)


def _worker_pids(pid: int) -> list[int]:
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds worker processes through /proc")
def test_killed_env_worker_is_replaced_and_the_run_completes(tmp_path):
    out = tmp_path / "run"
    proc = start_train(out, 16 * 8)
    wait_rows(out, 2, proc)
    workers = _worker_pids(proc.pid)
    assert len(workers) == 2, workers
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    assert "crashed" in err and "restarting it" in err
    rows = metrics(out)
    assert int(rows[-1]["worker_restarts"]) == 1
    assert_complete(out, 8)


def test_vector_env_replaces_a_dead_worker_then_gives_up():
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.envs.vector_env import PandaVectorEnv, StepResult, WorkerCrashed

    venv = PandaVectorEnv({"task": BUILTIN_TASKS["lift"], "horizon": 50}, num_envs=2, workers=2, max_restarts=1)
    try:
        venv.reset(seed=0)
        first_obs, _, _, _, first = venv.step(np.zeros((2, 4), np.float32))
        assert not first["crashed"].any() and "final_info" not in first
        os.kill(venv.worker_pids[0], signal.SIGKILL)
        time.sleep(0.5)
        obs, rewards, terminated, truncated, infos = venv.step(np.zeros((2, 4), np.float32))
        assert infos["crashed"].tolist() == [True, False] and infos["_crashed"].all()
        assert truncated.tolist() == [True, False] and not terminated.any() and rewards[0] == 0.0
        # the last scene and observation seen are the episode's final ones ...
        assert infos["_final_info"].tolist() == [True, False] and infos["_final_obs"].tolist() == [True, False]
        assert infos["final_info"]["scene"][0] == first["scene"][0]
        assert np.array_equal(infos["final_obs"][0], first_obs[0])
        assert infos["scene"][0].step == 0  # ... and the new worker's env starts an episode
        res = StepResult.from_infos(obs, rewards, terminated, truncated, infos)
        assert res.scenes[0] == first["scene"][0] and res.reset_scenes[0] is infos["scene"][0]
        assert res.crashed is not None and res.crashed.tolist() == [True, False]
        assert np.isfinite(obs).all()
        assert not venv.step(np.zeros((2, 4), np.float32))[4]["crashed"].any()  # the new worker steps
        os.kill(venv.worker_pids[1], signal.SIGKILL)
        time.sleep(0.5)
        with pytest.raises(WorkerCrashed, match=r"crashed 2 times, more than env.max_worker_restarts=1"):
            venv.step(np.zeros((2, 4), np.float32))
    finally:
        venv.close()


def test_trim_moves_work_after_the_checkpoint_aside(tmp_path, caplog):
    (tmp_path / "metrics.csv").write_text("iteration,env_steps\n0,16\n1,32\n2,48\n3,6")
    fb = [json.dumps({"step": s, "env": 0}) + "\n" for s in (3, 7, 8, 15, 16)]
    (tmp_path / "feedback.jsonl").write_text("".join(fb) + '{"step": 17, "en')
    moved = trim_to_checkpoint(tmp_path, last_iteration=1, vector_steps=16)
    assert moved == {"metrics": 2, "feedback": 2}
    assert (tmp_path / "metrics.csv").read_text() == "iteration,env_steps\n0,16\n1,32\n"
    assert [r["step"] for r in read_jsonl(tmp_path / "feedback.jsonl")] == [3, 7, 8, 15]
    assert (tmp_path / "metrics.discarded.csv").read_text() == "iteration,env_steps\n2,48\n3,6\n"
    aside = (tmp_path / "feedback.discarded.jsonl").read_text().splitlines()
    assert aside == ['{"step": 16, "env": 0}', '{"step": 17, "en']
    # a reader of the set-aside file gets a warning for the torn line, not an error
    assert read_jsonl(tmp_path / "feedback.discarded.jsonl") == [{"step": 16, "env": 0}]
    assert "torn last line" in caplog.text


def test_resume_refuses_a_changed_config_and_a_dir_without_checkpoint(tmp_path):
    from lafite_core.config import dump_config
    from lafite_core.training.resume import resume_config

    with pytest.raises(ConfigError, match=r"--resume .*: not a run directory"):
        resume_config(tmp_path, None)
    cfg = load_config(None, SMALL)
    (tmp_path / "config.yaml").write_text(dump_config(cfg))
    with pytest.raises(ConfigError, match=rf"no {RESUME_FILE} in it"):
        resume_config(tmp_path, None)
    (tmp_path / RESUME_FILE).write_bytes(b"")
    assert resume_config(tmp_path, load_config(None, [*SMALL, "train.total_steps=999"])).train.total_steps == 999
    with pytest.raises(ConfigError) as exc:
        resume_config(tmp_path, load_config(None, [*SMALL, "feedback.weight=2"]))
    assert "differs from the run's in ['feedback.weight']; e.g. feedback.weight was 1.0, now 2.0" in str(exc.value)
    (tmp_path / "metrics.csv").write_text("iteration,env_steps\n0,512\n1,1024\n")
    with pytest.raises(ConfigError, match=r"train.total_steps=999 is below the 1024 env steps this run has logged"):
        resume_config(tmp_path, load_config(None, [*SMALL, "train.total_steps=999"]))


# ---------------------------------------------------------------- malformed input, one line each

OPENAI = ["feedback.source=llm_openai", "feedback.options.base_url=http://127.0.0.1:9/v1"]

# (YAML text of the config file or None, --set overrides, expected message)
BAD_INPUT = [
    ("task: lift\nenv: [1, 2\n", [], "YAML syntax error at line 3, column 1: expected ',' or ']'"),
    ("env:\n\tnum_envs: 2\n", [], "YAML syntax error at line 2, column 1: found character '\\t'"),
    ("task: lift\nfeedback: {weight: 1\n", [], "YAML syntax error at line 3, column 1: expected ',' or '}'"),
    ("- a\n- b\n", [], "expected a mapping at the top level, received list"),
    ("!!python/object/apply:os.system ['echo pwned']\n", [], "could not determine a constructor"),
    ("trian: {}\n", [], "trian: unknown key; valid keys are ['env', 'eval', 'feedback', 'task', 'train']"),
    ("env: {num_env: 4}\n", [], "env.num_env: unknown key; valid keys are ['control_freq', 'groups', 'horizon'"),
    ("env: 3\n", [], "env: expected a mapping, received 3"),
    (None, ["env.num_envs=four"], "env.num_envs: expected an integer, received 'four'"),
    (None, ["env.num_envs=0"], "env.num_envs: must be >= 1, received 0"),
    (None, ["env.num_envs=2.5"], "env.num_envs: expected an integer, received 2.5"),
    (None, ["env.workers=true"], "env.workers: expected 'auto' or an integer >= 1, received True"),
    (None, ["env.horizon=0"], "env.horizon: must be >= 1, received 0"),
    (None, ["env.success_reward=-1"], "env.success_reward: must be >= 0, received -1.0"),
    (None, ["env.max_worker_restarts=-1"], "env.max_worker_restarts: must be >= 0, received -1"),
    (None, ["env.groups=0"], "env.groups: must be >= 1, received 0"),
    (None, ["env.workers=2", "env.groups=3"], "env.workers resolves to 2 here: raise env.workers (2) to at least 3,"),
    (None, ["train.learner=sac", "env.groups=2"], "env.groups: 2 overlaps PPO's rollout; the sac learner steps"),
    (None, ["feedback.weight=-1"], "feedback.weight: must be >= 0, received -1.0"),
    (None, ["feedback.weight=high"], "feedback.weight: expected a number, received 'high'"),
    (None, ["feedback.reference=previous"], "feedback.reference: expected one of ['since_last_verdict'"),
    (None, ["feedback.schedule=every_k"], "feedback.schedule: expected a mapping, received 'every_k'"),
    (None, ["feedback.schedule={name: 4}"], "feedback.schedule.name: expected a scheduler name, received 4"),
    (None, ["feedback.schedule.name=sometimes"], "feedback.schedule.name: unknown scheduler 'sometimes'; valid"),
    (None, ["feedback.schedule.k=0"], "feedback.schedule.k must be an integer >= 1; received 0"),
    (None, ["feedback.schedule.k=2.5"], "feedback.schedule.k must be an integer >= 1; received 2.5"),
    (None, ["feedback.schedule.kk=3"], "feedback.schedule: unknown option(s) ['kk'] for every_k"),
    (None, ["feedback.source=oracle"], "feedback.source: unknown source 'oracle'; valid sources are ['none'"),
    (None, ["feedback.rules.move=-1"], "feedback.rules.move: must be > 0, received -1"),
    (None, ["feedback.options.mistake=1.5"], "feedback.options.mistake must be in [0, 1]; received 1.5"),
    (None, ["feedback.options.colour=red"], "feedback.options: unknown option 'colour'; valid options are"),
    (None, ["feedback.rules.near=close"], "feedback.rules.near: expected a number, received 'close'"),
    (None, ["feedback.prompts.critic=x.txt"], "feedback.prompts.critic: expected observer/evaluator"),
    (None, [*OPENAI, "feedback.prompts.evaluator=nope.txt"], "feedback.prompts.evaluator: file 'nope.txt' not found"),
    (None, [*OPENAI, "feedback.prompts.evaluator=PROMPT_TYPO"], "names 'cub', not an object of task lift"),
    (None, [*OPENAI, "feedback.prompts.evaluator=PROMPT_FIELD"], "bad placeholder (AttributeError"),
    (None, [*OPENAI, "feedback.options.api_key=sk-secret"], "feedback.options.api_key: keys are never read from"),
    (None, [*OPENAI, "feedback.options.tools=some"], "feedback.options.tools: expected one of ['native'"),
    (None, [*OPENAI, "feedback.options.concurrency=0"], "feedback.options.concurrency: must be >= 1, received 0"),
    (None, [*OPENAI, "feedback.options.timeout_s=soon"], "feedback.options.timeout_s: expected float"),
    (None, ["task=lfit"], "task: unknown task 'lfit'; valid tasks are ['door', 'lift', 'nut_assembly_square'"),
    (None, ["task=3"], "task: expected a string, received 3"),
    (None, ["train.total_steps=-5"], "train.total_steps: must be >= 1, received -5"),
    (None, ["train.rsl_rl=[1]"], "train.rsl_rl: expected a mapping, received [1]"),
    (None, ["eval.episodes=all"], "eval.episodes: expected an integer, received 'all'"),
    (None, ["train.total_steps"], "--set 'train.total_steps': expected KEY=VALUE, e.g. train.total_steps=4000"),
    (None, ["=4"], "--set '=4': expected a dotted key such as feedback.weight"),
    (None, ["env.num_envs=[1,"], "--set env.num_envs: value '[1,' is not valid YAML"),
    (
        None,
        ["feedback.schedule={name: budget, budget: 200, budget: 2000}"],
        "--set feedback.schedule: value '{name: budget, budget: 200, budget: 2000}' is not valid YAML (key 'budget' "
        "is given twice)",
    ),
    ("task: lift\n", ["task.name=lift"], "--set task.name: 'task' is not a mapping"),
]


@pytest.mark.parametrize("text,overrides,message", BAD_INPUT, ids=[m[:40] for *_, m in BAD_INPUT])
def test_malformed_config_gets_one_line(text, overrides, message, tmp_path):
    prompts = {
        "PROMPT_TYPO": "Measure first, e.g. distance(gripper, cub).\n",
        "PROMPT_FIELD": "Judge the motion toward the {task.rech}.\n",
    }
    for key, body in prompts.items():
        (tmp_path / f"{key}.txt").write_text(body)
    for key in prompts:
        overrides = [o.replace(key, str(tmp_path / f"{key}.txt")) for o in overrides]
    path = None
    if text is not None:
        path = tmp_path / "bad.yaml"
        path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        check_run_config(load_config(path, overrides))
    msg = str(exc.value)
    assert message in msg
    assert "\n" not in msg
    assert "sk-secret" not in msg


def test_bad_input_table_is_large():
    assert len(BAD_INPUT) >= 30


@pytest.mark.parametrize(
    "args,message",
    [
        (["train", "--resume"], "lafite: error: --resume needs --out DIR: the run directory to continue"),
        (["train", "--resume", "--out", "{tmp}"], "not a run directory (the run stopped before its first"),
        (["eval", "{tmp}"], "not a run directory (no config.yaml)"),
        (["train", "--resume", "--out", "{tmp}/nope"], "/nope: no such directory; give the --out directory"),
        (["eval", "{tmp}/nope"], "not a run directory (it does not exist)"),
        (["eval", "{tmp}", "--episodes", "0"], "lafite: error: --episodes: must be >= 1, received 0"),
        (["compare", "{tmp}/none.yaml"], "compare config"),
    ],
)
def test_cli_errors_are_one_line(args, message, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    proc = subprocess.run([sys.executable, "-m", "lafite_core.cli", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
