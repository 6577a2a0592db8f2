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
from lafite_core.feedback.track import anchor_size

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


def test_policy_stats_feed_the_uncertainty_schedule_its_asks_follow_the_surprise():
    """A learner's own loop hands the uncertainty schedule its policy's log-probabilities."""
    calls = []

    def stats():  # every 3rd step very surprising (-log pi = 6), the others not (0.1)
        calls.append(1)
        return {"log_prob": np.array([-6.0 if len(calls) % 3 == 0 else -0.1])}

    env = FeedbackWrapper(
        gym.make("lafite/PandaLift-v0", horizon=HORIZON), source="rule_oracle", policy_stats=stats,
        schedule={"name": "uncertainty", "signal": "surprise", "rate": 0.25, "window": 16},
    )  # fmt: skip
    _, info = env.reset(seed=0)
    asked = []
    for step in range(1, 4 * HORIZON + 1):
        obs, reward, terminated, truncated, info = env.step(toward_cube(info["scene"]))
        if info["lafite"]["queried"]:
            asked.append(step)
        if terminated or truncated:
            _, info = env.reset()
    env.close()
    assert len(calls) == 4 * HORIZON  # once per step, before the step's schedule decides
    # until 16 scores are in, a token's worth of steps (1 in 4) is asked; then only where the policy was surprised
    assert [step for step in asked if step <= 16] == [4, 8, 12, 16], asked
    late = [step for step in asked if step > 16]
    assert late and all(step % 3 == 0 for step in late), asked
    # without the callback: refused before the first step, saying what to pass
    said = r"FeedbackWrapper: feedback.schedule uncertainty reads the policy's log_prob at every step; pass policy_"
    bare = gym.make("lafite/PandaLift-v0")
    with pytest.raises(ConfigError, match=said):
        FeedbackWrapper(bare, schedule={"name": "uncertainty", "signal": "surprise"})
    bare.close()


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


@pytest.mark.parametrize("mode", ["same_step", "next_step"])
def test_observe_anchor_appends_the_motion_since_the_reference_state(mode):
    """Each observation ends with every object's displacement since the env's reference state,
    the opening's change, and the steps since the reference and since the last query (/ 32),
    checked against the anchor rule kept here: the reference moves on a +1 or -1 only."""
    same = mode == "same_step"
    autoreset = gym.vector.AutoresetMode.SAME_STEP if same else gym.vector.AutoresetMode.NEXT_STEP
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("lafite/PandaLift-v0", horizon=HORIZON)] * 2,
                                    autoreset_mode=autoreset)  # fmt: skip
    base = venv.single_observation_space.shape[0]
    env = FeedbackVectorWrapper(venv, source="rule_oracle", schedule={"name": "every_k", "k": 3}, observe_anchor=True)
    n = anchor_size(env.teacher.loop.task)
    assert n == 3 * 3 + 1 + 2 and env.single_observation_space.shape == (base + n,)  # gripper, cube, goal
    obs, infos = env.reset(seed=0)
    assert obs.shape == (2, base + n) and not obs[:, base:].any()
    anchor, counts, resetting = list(infos["scene"]), [[0, 0], [0, 0]], [False, False]

    def expected(now, i):
        moved = [
            a - b for name in ("gripper", "cube", "goal") for a, b in zip(now.position(name), anchor[i].position(name))
        ]
        return np.array([*moved, now.gripper_opening - anchor[i].gripper_opening, *np.array(counts[i]) / 32])

    decisive = 0
    for t in range(2 * HORIZON + 2):
        sway = 1.0 if (t // 4) % 2 else -1.0  # toward the cube, then back: both verdicts, and neutral ones
        acts = np.stack([np.append(toward_cube(s)[:3] * sway, -1.0) for s in infos["scene"]]).astype(np.float32)
        obs, _, terminated, truncated, infos = env.step(acts)
        lf, ended = infos["lafite"], terminated | truncated
        for i in range(2):
            if resetting[i]:  # next_step: this step started env i's next episode
                assert not obs[i, base:].any()
                anchor[i], counts[i] = infos["scene"][i], [0, 0]
                continue
            now = infos["final_info"]["scene"][i] if same and ended[i] else infos["scene"][i]
            counts[i] = [counts[i][0] + 1, 0 if lf["queried"][i] else counts[i][1] + 1]
            if lf["score"][i] != 0:
                anchor[i], counts[i][0] = now, 0
                decisive += 1
            seen = infos["final_obs"][i] if same and ended[i] else obs[i]
            assert seen.shape == (base + n,)
            np.testing.assert_allclose(seen[base:], expected(now, i), atol=1e-5)
            if same and ended[i]:  # the observation returned is the next episode's first
                assert not obs[i, base:].any()
                anchor[i], counts[i] = infos["scene"][i], [0, 0]
        resetting = list(ended) if not same else resetting
    env.teacher.steps = 1000  # a resumed run starts at its saved step count: the counts start as a fresh run's
    env.reset(seed=1)
    obs, _, _, _, infos = env.step(acts)
    np.testing.assert_allclose(obs[:, -1], np.where(infos["lafite"]["queried"], 0, 1) / 32)
    env.close()
    assert decisive >= 4


def test_the_wrappers_refuse_other_envs_and_spread_credit():
    with pytest.raises(TypeError, match=r"FeedbackWrapper: expected an env made from a Lafite task .* CartPole"):
        FeedbackWrapper(gym.make("CartPole-v1"))
    with pytest.raises(ConfigError, match="credit: 'spread' rewrites rewards already stored"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), credit="spread")
    with pytest.raises(ConfigError, match="advice: 'loss' adds a pass to the ppo learner's update, which a wrapper"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), advice="loss")
    with pytest.raises(ConfigError, match="unknown source 'oracle'"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), source="oracle")
    # a feedback model paces its answers by the run's length: without one it would never ask
    with pytest.raises(ConfigError, match=r"feedback.model spreads its 200 teacher answers over the run: pass total_"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), model={"budget": 200})
    with pytest.raises(ConfigError, match=r"a budget schedule spreads its questions over the run: pass total_steps="):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), schedule={"name": "budget", "budget": 100})
    with pytest.raises(ConfigError, match=r"weight_schedule anneals over the run: pass total_steps= .* received 0"):
        FeedbackWrapper(gym.make("lafite/PandaLift-v0"), weight_schedule={"final": 0.0})
    # close() closes the teacher once: a second call does nothing
    closes = []
    env = FeedbackWrapper(gym.make("lafite/PandaLift-v0"))
    env.teacher.source.close = lambda: closes.append(1)
    env.close()
    env.close()
    assert closes == [1]


def test_stable_baselines3_trains_through_the_teacher(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # SB3's default logger makes a folder: not in /tmp
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from lafite_core.envs.vector_env import PandaVectorEnv
    from lafite_core.sb3 import LafiteVecEnv

    nextstep = gym.vector.SyncVectorEnv([lambda: gym.make("lafite/PandaLift-v0")])  # Gymnasium's default
    with pytest.raises(ValueError, match="expected a vector env with same-step autoreset; received autoreset_mode"):
        LafiteVecEnv(nextstep)  # SB3 would store its reset-only steps as transitions
    nextstep.close()
    venv = PandaVectorEnv({"task": "lift", "horizon": HORIZON}, num_envs=2, workers=1)
    env = VecMonitor(LafiteVecEnv(venv, source="rule_oracle", total_steps=128, out=tmp_path))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    from lafite_core.feedback.sources import StopTraining, set_run_stopping

    set_run_stopping(True)  # lafite train's first signal: not one more step
    try:
        with pytest.raises(StopTraining, match="told to stop"):
            env.step_async(np.zeros((2, 4)))
    finally:
        set_run_stopping(False)
    env.close()
    assert model.num_timesteps == 128
    assert len(model.ep_info_buffer) == 128 // HORIZON  # whole episodes reached SB3's monitor
    logged = read_jsonl(tmp_path / "feedback.jsonl")
    assert len(logged) == 128 // 4  # every_k k = 4 over 2 envs x 64 steps
    assert {r["env"] for r in logged} == {0, 1}
