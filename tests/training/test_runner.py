"""LafiteRunner and LafiteRslEnv built directly on a fake vector env (a point gripper that moves
toward a cube, no physics), as rsl-rl tests its runner: iterations and their metrics rows,
checkpoints that restore the policy, the teacher's verdicts in the rewards, a source's stop and a
failing teacher as typed outcomes."""

from __future__ import annotations

import csv
import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from lafite_core import FeedbackSource, SceneState, Verdict
from lafite_core.config import config_from_dict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import FeedbackLoop
from lafite_core.feedback.schedulers import EveryK
from lafite_core.feedback.sources import StopTraining
from lafite_core.training.resume import RESUME_FILE
from lafite_core.training.rsl_env import LafiteRslEnv
from lafite_core.training.run import Run
from lafite_core.training.runner import METRICS_FIELDS, make_runner

LIFT = BUILTIN_TASKS["lift"]
CUBE = np.array([0.0, 0.0, 0.83])
HORIZON, ENVS, STEPS = 12, 4, 8


class PointReach(gym.Env):
    """The gripper moves by 2 cm per unit of action along x, y, z; the cube stays put."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = CUBE + self.np_random.uniform(-0.2, 0.2, 3) + [0, 0, 0.1]
        self.t = 0
        return self._obs(), {"scene": self._scene()}

    def step(self, action):
        self.pos = self.pos + 0.02 * np.clip(action[:3], -1, 1)
        self.t += 1
        return self._obs(), 0.0, False, self.t >= HORIZON, {"scene": self._scene()}

    def _obs(self):
        return np.concatenate([self.pos, CUBE - self.pos]).astype(np.float32)

    def _scene(self):
        objects = {"gripper": tuple(self.pos), "cube": tuple(CUBE), "goal": tuple(CUBE + [0, 0, 0.1])}
        return SceneState(objects=objects, gripper_opening=0.08, step=self.t)


class FakeVectorEnv(gym.vector.SyncVectorEnv):
    """What LafiteRslEnv needs of a PandaVectorEnv: Gymnasium's vector API plus frames and restarts."""

    def __init__(self, n):
        super().__init__([PointReach] * n, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.num_actions, self.frames, self.restarts = 4, None, 0


class Closer(FeedbackSource):
    """Good when the gripper came 1 cm closer to the cube since the reference, bad when it went away;
    optionally fails or stops training after some queries."""

    name = "closer"

    def __init__(self, fail=False, stop_after=None):
        self.fail, self.stop_after, self.asked = fail, stop_after, 0

    def judge(self, queries):
        self.asked += len(queries)
        if self.fail:
            raise ConnectionError("server down")
        if self.stop_after is not None and self.asked > self.stop_after:
            raise StopTraining("the person quit")
        out = []
        for q in queries:
            d = q.transition.after.distance("gripper", "cube") - q.transition.before.distance("gripper", "cube")
            out.append(Verdict(1 if d < -0.01 else -1 if d > 0.01 else 0, source=self.name))
        return out


def build(tmp_path, source, max_error_rate=0.9):
    cfg = config_from_dict(
        {
            "env": {"num_envs": ENVS, "horizon": HORIZON},
            "feedback": {"source": "none", "max_error_rate": max_error_rate},
            "train": {"seed": 0, "rsl_rl": {"num_steps_per_env": STEPS, "save_interval": 2}},
        }
    )
    venv = FakeVectorEnv(ENVS)
    loop = FeedbackLoop(LIFT, source=source, scheduler=EveryK(ENVS, k=2), describe=describe_transition, num_envs=ENVS)
    env = LafiteRslEnv(venv, loop, HORIZON, seed=0)
    runner = make_runner(env, cfg, str(tmp_path), None)
    fh = (tmp_path / "metrics.csv").open("w", newline="")
    writer = csv.DictWriter(fh, fieldnames=METRICS_FIELDS, extrasaction="ignore")
    writer.writeheader()
    run = Run(cfg, tmp_path, source, loop.scheduler, loop, venv, {}, env, runner, writer, fh, io.StringIO())
    runner.attach(run)
    runner.current_learning_iteration = 0
    return run


def rows(tmp_path):
    return list(csv.DictReader((tmp_path / "metrics.csv").open()))


def test_iterations_write_rows_checkpoints_and_the_teachers_rewards(tmp_path):
    run = build(tmp_path, Closer())
    run.runner.learn(4)
    run.metrics_file.close()
    assert run.runner.outcome == {}
    got = rows(tmp_path)
    assert [int(r["env_steps"]) for r in got] == [ENVS * STEPS * (i + 1) for i in range(4)]
    # every_k k=2 on 4 envs: each env asked every other step
    assert sum(int(r["queries"]) for r in got) == 4 * ENVS * STEPS // 2
    assert sum(int(r["good"]) + int(r["bad"]) for r in got) > 0  # the verdicts reached the rows
    assert sum(int(r["episodes"]) for r in got) == ENVS * (4 * STEPS // HORIZON)  # truncated at the horizon
    assert (tmp_path / RESUME_FILE).is_file() and (tmp_path / "model_1.pt").is_file()
    assert (tmp_path / "model_3.pt").is_file()  # the last iteration is always saved


def test_a_checkpoint_restores_the_policy(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    run = build(tmp_path / "a", Closer())
    run.runner.learn(2)
    obs = TensorDict({"policy": torch.randn(5, 6)}, batch_size=[5])
    act = run.runner.get_inference_policy()(obs)
    other = build(tmp_path / "b", Closer())
    assert not torch.allclose(other.runner.get_inference_policy()(obs), act)
    other.runner.load(str(tmp_path / "a" / RESUME_FILE))
    assert torch.allclose(other.runner.get_inference_policy()(obs), act)


@pytest.mark.parametrize("fail", [False, True])
def test_a_stop_and_a_failing_teacher_end_with_their_outcome(tmp_path, fail):
    run = build(tmp_path, Closer(fail=fail, stop_after=None if fail else 40), max_error_rate=0.5)
    run.runner.learn(6)
    run.metrics_file.close()
    done = len(rows(tmp_path))
    if fail:  # every query failed: stopped once the window held enough of them
        assert "exceeds feedback.max_error_rate 0.5" in run.runner.outcome["failing"] and done < 6
        assert run.loop.errors_total == sum(int(r["teacher_errors"]) for r in rows(tmp_path))
    else:  # 16 queries a rollout: the third rollout asks the 41st
        assert run.runner.outcome == {"stopped": "the person quit"} and done == 2
        assert (tmp_path / "model_1.pt").is_file()
