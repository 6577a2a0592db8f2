"""The ``sac`` learner (``train.learner: sac``, Stable-Baselines3's SAC) from the user's side: a
``lafite train`` run through the teacher writes a PPO run's directory, ``lafite eval`` reads it, the
same seed gives the same run, a run killed with SIGKILL resumes with nothing lost, and bad settings
get one line each."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from conftest import lafite, sets

from lafite_core.config import ConfigError, config_from_dict
from lafite_core.training.run_setup import check_run_config

pytest.importorskip("stable_baselines3")

SAC_RUN = [
    "task=lift",
    "env.num_envs=4",
    "env.workers=1",
    "env.horizon=50",
    "train.learner=sac",
    "train.total_steps=800",
    "train.options.learning_starts=200",
    "train.options.batch_size=32",
    "train.options.gradient_steps=2",
    "train.options.log_every=200",
    "train.options.checkpoint_every=400",
    "train.options.policy_kwargs={net_arch: [32, 32]}",
    "eval.episodes=2",
]
TIMING = {"steps_per_s", "wall_s", "collect_s", "learn_s", "mean_latency_s"}


def _rows(run):
    with open(run / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _records(run):
    return [json.loads(line) for line in (run / "feedback.jsonl").read_text().splitlines()]


def _untimed(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_sac_trains_through_the_teacher_writes_a_run_and_the_same_seed_gives_the_same_run(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    sb3_dirs = set(Path(tempfile.gettempdir()).glob("SB3-*"))
    proc = lafite("train", "--out", str(a), "--no-progress", *sets(SAC_RUN))
    assert set(Path(tempfile.gettempdir()).glob("SB3-*")) == sb3_dirs  # SB3's logger writes no folder of its own
    assert "eval success" in proc.stderr
    said = f"no config file: the built-in defaults with {len(SAC_RUN)} --set: task lift, teacher rule_oracle, 800 env"
    assert said in proc.stderr
    for name in ("config.yaml", "metrics.csv", "feedback.jsonl", "resume.pt", "eval.json", "curves.png"):
        assert (a / name).is_file(), name
    assert sorted(p.name for p in a.glob("model_*.zip")) == ["model_0.zip", "model_400.zip", "model_800.zip"]
    assert list(a.glob("events.out.tfevents.*")), "no TensorBoard events"
    rows = _rows(a)
    assert [int(r["env_steps"]) for r in rows] == [200, 400, 600, 800]
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]
    # (800 - 200) env steps after learning starts = 150 vector steps, 2 gradient steps each
    assert int(rows[-1]["gradient_steps"]) == 300
    assert rows[0]["value_loss"] == "" and float(rows[-1]["value_loss"]) > 0 and rows[-1]["ent_coef"] != ""
    records = _records(a)
    # every_k k = 4, and an episode's last step (horizon 50)
    assert sum(int(r["queries"]) for r in rows) == len(records) == 800 // 4 + 800 // 50 // 2
    assert sum(int(r["episodes"]) for r in rows) == 800 // 50
    # the config written is the one given (SB3 writes into the dicts it is handed: not into the config)
    assert yaml.safe_load((a / "config.yaml").read_text())["train"]["options"]["policy_kwargs"] == {
        "net_arch": [32, 32]
    }
    ev = json.loads((a / "eval.json").read_text())
    assert ev["episodes"] == 2 and ev["train_env_steps"] == 800

    # lafite eval reads the run's latest model_<env steps>.zip with the teacher off
    out = lafite("eval", str(a), "--episodes", "2")
    assert json.loads(out.stdout)["checkpoint"] == "model_800.zip"
    import importlib.util

    if importlib.util.find_spec("imageio"):  # the video extra (CI installs it): the SAC policy on camera
        import imageio.v3 as iio

        said = lafite("eval", str(a), "--video", "clip.gif", "--episodes", "1").stderr
        frames = iio.imread(a / "clip.gif", index=None)
        assert f"{frames.shape[0]} frames" in said and 2 <= frames.shape[0] <= 51  # the first, then one per step
    import torch
    from tensordict import TensorDict

    from lafite_core.training.saved_runs import evaluate_run, load_policy

    sampled = evaluate_run(a, 2, stochastic=True)  # SAC's squashed Gaussian, sampled
    assert sampled["path"].endswith("eval-model_800-2ep-stochastic.json") and sampled["policy"] == "stochastic"
    mean, sample = load_policy(a)[2], load_policy(a, stochastic=True)[2]
    td = TensorDict({"policy": torch.randn(3, 60)}, batch_size=[3])  # Lift's 60 observation entries
    assert torch.equal(mean(td), mean(td)) and not torch.allclose(sample(td), sample(td))

    # same seed, same run (in this process this time)
    from lafite_core.config import load_config
    from lafite_core.training.train import train

    result = train(load_config(a / "config.yaml"), b, progress=False)
    assert result.outcome == "evaluated"
    assert _untimed(_rows(b)) == _untimed(rows)
    drop = ("latency_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in _records(b)] == [
        {k: v for k, v in r.items() if k not in drop} for r in records
    ]
    assert json.loads((b / "eval.json").read_text())["per_episode"] == ev["per_episode"]


def test_a_sac_run_killed_with_sigkill_resumes_from_its_checkpoint_with_nothing_lost(tmp_path):
    run = tmp_path / "run"
    # rows every 300 env steps, checkpoints every 400: a checkpoint writes the row of the steps before it
    overrides = [*SAC_RUN, "train.total_steps=2400", "train.options.log_every=300", "eval.episodes=0"]
    cmd = [sys.executable, "-m", "lafite_core.cli", "train", "--out", str(run), "--no-progress", *sets(overrides)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not (run / "model_800.zip").exists():
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            time.sleep(0.2)
        assert (run / "model_800.zip").exists(), "no checkpoint at 800 env steps within 300 s"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    logged = _rows(run)
    resumed = lafite("train", "--out", str(run), "--resume")
    assert "resuming from the checkpoint at env step 800" in resumed.stderr
    assert "done again" in resumed.stderr
    rows = _rows(run)
    assert [int(r["iteration"]) for r in rows] == list(range(len(rows)))
    assert int(rows[-1]["env_steps"]) == 2400
    kept = [r for r in logged if int(r["env_steps"]) <= 800]
    assert [int(r["env_steps"]) for r in kept] == [300, 400, 600, 800]
    assert rows[: len(kept)] == kept  # the rows up to the checkpoint are kept as written
    records = _records(run)
    steps = [(r["step"], r["env"]) for r in records]
    assert len(steps) == len(set(steps)), "a query is recorded twice"
    assert sum(int(r["queries"]) for r in rows) == len(records)
    assert max(r["step"] for r in records) < 2400 // 4  # 600 vector steps
    # as many as a run never killed records (the checkpoint falls on an episode boundary here)
    assert len(records) == 2400 // 4 + 2400 // 50 // 2
    # the replay buffer came back with the run: at the end it holds every transition since the start
    import io

    import torch
    from stable_baselines3.common.save_util import load_from_pkl

    def replay():
        return load_from_pkl(io.BytesIO(torch.load(run / "resume.pt", weights_only=False)["replay"]))

    assert replay().size() * replay().n_envs == 2400
    # extended by 400 env steps: the buffer grows to the new length (buffer_size: null) and keeps them all
    lafite("train", "--out", str(run), "--resume", "--set", "train.total_steps=2800")
    buffer = replay()
    assert buffer.buffer_size * buffer.n_envs == 2800 and buffer.size() * buffer.n_envs == 2800
    assert int(_rows(run)[-1]["env_steps"]) == 2800


def test_sigint_stops_a_sac_run_at_once_with_a_checkpoint_of_where_it_stopped(tmp_path):
    import torch

    run = tmp_path / "run"
    overrides = [*SAC_RUN, "train.total_steps=100000", "eval.episodes=0"]
    cmd = [sys.executable, "-m", "lafite_core.cli", "train", "--out", str(run), "--no-progress", *sets(overrides)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not (run / "model_400.zip").exists():
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted by SIGINT" in err and f"resume with: lafite train --out {run} --resume" in err
    state = torch.load(run / "resume.pt", weights_only=False)["lafite"]
    rows = _rows(run)
    assert state["env_steps"] == int(rows[-1]["env_steps"]) >= 400  # saved where it stopped, its row written
    assert (run / f"model_{state['env_steps']}.zip").is_file() and not (run / "eval.json").exists()
    assert max(r["step"] for r in _records(run)) < state["vector_steps"]  # no question after the checkpoint


@pytest.mark.parametrize("learner", ["sac", "tqc", "crossq"])
def test_critic_anchor_shows_the_reference_state_to_the_critics_only(tmp_path, learner):
    """Each off-policy learner trains through the teacher with critic_anchor and evaluates without
    one: its actor reads the task's observation, its critics the anchor's entries too."""
    import io

    import numpy as np
    import torch

    from lafite_core.envs.tasks import builtin_task
    from lafite_core.feedback.track import anchor_size
    from lafite_core.training.offpolicy import algorithm_class
    from lafite_core.training.sac_policy import TaskPart

    over = [*SAC_RUN, f"train.learner={learner}", "train.total_steps=400", "train.options.learning_starts=100",
            "train.options.critic_anchor=true", "eval.episodes=1"]  # fmt: skip
    if learner == "crossq":  # no target networks: no tau; small critics for the test
        over += ["train.options.policy_kwargs={net_arch: [32, 32]}"]
    run = tmp_path / "run"
    proc = lafite("train", "--out", str(run), "--no-progress", *sets(over))
    assert "eval success" in proc.stderr  # evaluated with the teacher off: the actor needs no anchor
    n = anchor_size(builtin_task("lift"))
    model = algorithm_class(learner).load(run / "model_400.zip", device="cpu")
    model.policy.set_training_mode(False)
    full = model.observation_space.shape[0]
    actor, critic = model.actor, model.critic
    assert isinstance(actor.features_extractor, TaskPart) and actor.features_dim == full - n
    assert critic.features_extractor.features_dim == full  # the critics read the anchor's entries too
    obs = np.random.default_rng(0).normal(size=(3, full)).astype(np.float32)
    tail = obs.copy()
    tail[:, -n:] = 7.0
    assert np.array_equal(model.predict(obs, deterministic=True)[0], model.predict(tail, deterministic=True)[0])
    with torch.no_grad():
        acts = torch.zeros(3, 4)
        q, q_tail = critic(torch.as_tensor(obs), acts)[0], critic(torch.as_tensor(tail), acts)[0]
    assert not torch.allclose(q, q_tail)
    state = torch.load(run / "resume.pt", weights_only=False)
    model.load_replay_buffer(io.BytesIO(state["replay"]))
    rb = model.replay_buffer
    stored = (rb.observations if rb.full else rb.observations[: rb.pos])[..., -n:]
    assert stored.shape[-1] == n and np.abs(stored[..., -2:]).max() > 0  # steps since the anchor and the query


def _sac(**train):
    return {"train": {"learner": "sac", **train}}


BAD = [
    (
        {"train": {"learner": "dqn"}},
        r"train.learner: unknown learner 'dqn'; valid learners are \['crossq', 'ppo', 'sac', 'tqc'\]",
    ),
    (_sac(options={"n_epochs": 8}), r"train.options.n_epochs: not an option of the sac learner; valid options are \["),
    (_sac(options={"log_every": 0}), r"train.options.log_every"),
    (_sac(options={"batch_size": "big"}), r"train.options.batch_size: expected an integer >= 1, received 'big'"),
    (_sac(options={"ent_coef": "sometimes"}), r"train.options: Stable-Baselines3's SAC rejected the settings: Value"),
    ({"train": {"options": {"batch_size": 8}}}, r"train.options.batch_size: the ppo learner takes no train.options"),
    ({**_sac(), "feedback": {"credit": "spread"}}, r"credit: 'spread' rewrites .* the sac learner cannot"),
    ({**_sac(), "feedback": {"schedule": {"name": "uncertainty"}}}, r"uncertainty reads PPO's value estimates"),
    (_sac(options={"optimize_memory_usage": True}), r"train.options.optimize_memory_usage: true keeps no next"),
    (
        _sac(options={"critic_anchor": True, "policy_kwargs": {"share_features_extractor": True}}),
        r"train.options.critic_anchor: the actor and the critics read different inputs",
    ),
    (_sac(options={"critic_anchor": "yes"}), r"train.options.critic_anchor"),
    ({**_sac(), "feedback": {"advice": "loss"}}, r"'loss' adds a pass to the ppo learner's update, which the sac"),
]


@pytest.mark.parametrize("data, message", BAD)
def test_bad_learner_settings_are_one_line_errors(data, message):
    with pytest.raises(ConfigError, match=message) as err:
        check_run_config(config_from_dict(data))
    assert "\n" not in str(err.value)


def test_a_missing_stable_baselines3_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import fails as if not installed
    with pytest.raises(ConfigError, match=r'train.learner: sac needs stable-baselines3: pip install "lafite\[sb3\]"'):
        check_run_config(config_from_dict(_sac()))
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)
    with pytest.raises(ConfigError, match=r'train.learner: tqc needs sb3-contrib: pip install "lafite\[sb3\]"'):
        check_run_config(config_from_dict({"train": {"learner": "tqc"}}))


def test_an_extended_runs_replay_buffer_grows_in_order_and_never_shrinks():
    from types import SimpleNamespace

    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.buffers import ReplayBuffer

    from lafite_core.training.offpolicy import grow_replay

    space = gym.spaces.Box(-10, 10, (1,), np.float32)
    buf = ReplayBuffer(10, space, space, device="cpu", n_envs=2)  # 5 rows of 2 envs
    for t in range(7):  # wraps: rows 2-6 are kept, the oldest at pos 2
        x = np.full((2, 1), t, np.float32)
        buf.add(x, x + 1, x, np.full(2, t, np.float32), np.zeros(2), [{}, {}])
    model = SimpleNamespace(replay_buffer=buf, buffer_size=10)
    grow_replay(model, 4)  # a shorter run: kept whole
    assert model.replay_buffer is buf
    grow_replay(model, 20)
    new = model.replay_buffer
    assert (new.buffer_size, new.pos, new.full, model.buffer_size) == (10, 5, False, 20)
    assert new.observations[:5, :, 0].tolist() == [[t, t] for t in range(2, 7)]
    assert new.next_observations[:5, 0, 0].tolist() == [3, 4, 5, 6, 7] and new.rewards[:5, 1].tolist() == [
        2,
        3,
        4,
        5,
        6,
    ]


def test_a_person_quitting_inside_a_rollout_resumes_with_the_budget_spent_exactly_once(tmp_path):
    """``train_freq: 20``: a quit raised inside a 20-step rollout is checkpointed with the
    scheduler's state after the last finished step, not the rollout's first: the resumed run asks
    the rest of its budget, never a question twice."""
    import torch

    from lafite_core import FeedbackSource, StopTraining, Verdict, hookimpl
    from lafite_core.config import load_config
    from lafite_core.plugins import make_plugin_manager, register_plugin
    from lafite_core.training.train import train

    quits = [130]  # the person quits once, at the 130th question (asked mid-rollout)

    class Quitter(FeedbackSource):
        name = "quitter"

        def __init__(self, task, options, ctx=None):
            self.asked = 0

        def judge(self, queries):
            self.asked += len(queries)
            if quits and self.asked >= quits[0]:
                quits.clear()
                raise StopTraining("the person quit")
            return [Verdict(1, source=self.name) for _ in queries]

    class Plugin:
        @hookimpl
        def register_feedback_sources(self, register):
            register("quitter", Quitter)

    pm = make_plugin_manager()
    register_plugin(pm, Plugin(), "quitter")
    overrides = [
        *SAC_RUN,
        "train.total_steps=2400",
        "train.options.train_freq=20",
        "train.options.gradient_steps=1",
        "train.options.checkpoint_every=800",
        "feedback.source=quitter",
        "feedback.schedule={name: budget, budget: 300}",
        "eval.episodes=0",
    ]
    cfg = load_config(None, overrides)
    run = tmp_path / "run"
    stopped = train(cfg, run, pm=pm, progress=False)
    assert stopped.outcome == "stopped" and not quits
    state = torch.load(run / "resume.pt", weights_only=False)["lafite"]
    assert state["vector_steps"] % 20 != 0  # the quit came inside a rollout
    assert state["scheduler"]["used"] == len(_records(run))  # its answers, all recorded
    done = train(load_config(run / "config.yaml"), run, pm=pm, progress=False, resume=True)
    assert done.outcome in ("trained", "evaluated"), done.outcome
    records = _records(run)
    steps = [(r["step"], r["env"]) for r in records]
    assert len(steps) == len(set(steps)), "a query is recorded twice"
    assert len(records) == 300 == sum(int(r["queries"]) for r in _rows(run))
