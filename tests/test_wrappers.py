"""Teacher feedback for other RL libraries: the Gymnasium wrappers and the SB3 VecEnv (real
robosuite Lift, the rule oracle): the reward is the task's plus weight x the verdict on queried
steps and the task's elsewhere, resets are never queries, every query is logged, and SB3's PPO
trains through it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lafite_core import FeedbackVectorWrapper, FeedbackWrapper
from lafite_core.config import ConfigError
from lafite_core.feedback.jsonl import read_jsonl

HORIZON = 12


def toward_cube(scene, opening=1.0):
    """An action that moves the gripper 2/3 of the way to the cube (fingers open)."""
    g, c = np.array(scene.position("gripper")), np.array(scene.position("cube"))
    return np.append(np.clip((c - g) * 20, -1, 1), -opening).astype(np.float32)


def test_the_wrapper_adds_weight_times_the_verdict_on_queried_steps_only(tmp_path):
    env = FeedbackWrapper(
        gym.make("lafite/PandaLift-v0", horizon=HORIZON), source="rule_oracle",
        schedule={"name": "every_k", "k": 3}, weight=0.5, out=tmp_path,
    )  # fmt: skip
    _, info = env.reset(seed=0)
    rows = []
    for _ in range(2 * HORIZON):
        obs, reward, terminated, truncated, info = env.step(toward_cube(info["scene"]))
        rows.append((reward, info["lafite"]))
        if terminated or truncated:
            _, info = env.reset()
    env.close()
    for reward, lf in rows:
        assert reward == pytest.approx(lf["task_reward"] + 0.5 * lf["score"])
        assert lf["feedback"] == 0.5 * lf["score"] and lf["source"] == "rule_oracle"
        assert lf["queried"] or lf["score"] == 0
    queried = [lf for _, lf in rows if lf["queried"]]
    assert len(queried) == 2 * (HORIZON // 3)  # every 3rd step of each episode
    assert any(lf["score"] == 1 for lf in queried)  # moving onto the cube is a good move
    logged = read_jsonl(tmp_path / "feedback.jsonl")
    assert [r["score"] for r in logged] == [lf["score"] for lf in queried]


@pytest.mark.parametrize("mode", ["same_step", "next_step"])
def test_the_vector_wrapper_in_both_autoreset_modes(mode):
    autoreset = {"same_step": gym.vector.AutoresetMode.SAME_STEP, "next_step": gym.vector.AutoresetMode.NEXT_STEP}
    venv = gym.vector.SyncVectorEnv(
        [lambda: gym.make("lafite/PandaLift-v0", horizon=HORIZON)] * 2, autoreset_mode=autoreset[mode]
    )
    env = FeedbackVectorWrapper(venv, source="rule_oracle", schedule={"name": "every_k", "k": 1}, weight=2.0)
    _, infos = env.reset(seed=0)
    scenes = list(infos["scene"])
    queried, steps = [], 2 * HORIZON + 2
    for _ in range(steps):
        _, rewards, terminated, truncated, infos = env.step(np.stack([toward_cube(s) for s in scenes]))
        lf = infos["lafite"]
        assert np.allclose(rewards, lf["task_reward"] + 2.0 * lf["score"])
        queried.append(lf["queried"].copy())
        scenes = list(infos["scene"])
    env.close()
    asked = np.array(queried)
    if mode == "same_step":
        assert asked.all()  # k = 1: every step of every env
    else:  # the step after an episode's end resets that env: not a query
        resets = [HORIZON, 2 * HORIZON + 1]
        assert not asked[resets].any() and asked[[i for i in range(steps) if i not in resets]].all()


def test_the_wrappers_refuse_other_envs_and_spread_credit():
    with pytest.raises(TypeError, match=r"FeedbackWrapper: expected an env made from a Lafite task .* CartPole"):
        FeedbackWrapper(gym.make("CartPole-v1"))
    with pytest.raises(ConfigError, match="credit: 'spread' rewrites rewards already stored"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), credit="spread")
    with pytest.raises(ConfigError, match="unknown source 'oracle'"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), source="oracle")


def test_stable_baselines3_trains_through_the_teacher(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from lafite_core.envs.vector_env import PandaVectorEnv
    from lafite_core.sb3 import LafiteVecEnv

    venv = PandaVectorEnv({"task": "lift", "horizon": HORIZON}, num_envs=2, workers=1)
    env = VecMonitor(LafiteVecEnv(venv, source="rule_oracle", total_steps=128, out=tmp_path))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    env.close()
    assert model.num_timesteps == 128
    assert len(model.ep_info_buffer) == 128 // HORIZON  # whole episodes reached SB3's monitor
    logged = read_jsonl(tmp_path / "feedback.jsonl")
    assert len(logged) == 128 // 4  # every_k k = 4 over 2 envs x 64 steps
    assert {r["env"] for r in logged} == {0, 1}
