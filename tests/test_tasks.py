import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lafite_core  # noqa: F401  (registers the gym ids)
from lafite_core.tasks import BUILTIN_TASKS

TASKS = sorted(BUILTIN_TASKS)


@pytest.mark.parametrize("name", TASKS)
def test_check_env_and_spaces(envs, name):
    env = envs[name]
    check_env(env, skip_render_check=True)
    assert env.action_space.shape == (4,)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    scene = info["scene"]
    assert set(BUILTIN_TASKS[name].objects) | {"gripper"} == set(scene.objects)
    assert scene.step == 0 and not scene.success


@pytest.mark.parametrize("name", TASKS)
def test_seeded_reset_and_steps_reproduce(envs, name):
    env = envs[name]
    actions = np.random.default_rng(0).uniform(-1, 1, (10, 4)).astype(np.float32)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in actions:
            out.append(env.step(a)[0])
        return np.stack(out)

    a, b, c = rollout(7), rollout(7), rollout(8)
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert not np.allclose(a[0], c[0]), "different seeds gave the same initial scene"


def test_gym_make_ids():
    for task in BUILTIN_TASKS.values():
        assert task.env_id in gym.registry
    env = gym.make("lafite/PandaLift-v0", success_reward=5.0, horizon=3)
    env.reset(seed=0)
    for _ in range(3):
        _, r, term, trunc, info = env.step(np.zeros(4, np.float32))
    assert trunc and not term and r == 0.0 and info["scene"].step == 3
    env.close()


def test_success_pays_reward_and_terminates(envs):
    from scripted import LiftSolver

    env = envs["lift"]
    _, info = env.reset(seed=0)
    solver, scene = LiftSolver(), info["scene"]
    for _ in range(100):
        _, r, term, trunc, info = env.step(solver(scene).astype(np.float32))
        scene = info["scene"]
        if term or trunc:
            break
    assert term and not trunc and r == env.success_reward and scene.success and scene.grasped


def test_unknown_task_lists_valid_names():
    from lafite_core.panda_env import PandaTaskEnv

    with pytest.raises(ValueError, match=r"unknown task 'lfit'; valid tasks are \['door', 'lift'"):
        PandaTaskEnv("lfit")


def test_phases():
    from lafite_core.values import SceneState

    lift = BUILTIN_TASKS["lift"]
    far = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    near = SceneState(objects={"gripper": (0, 0, 0.84), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    held = SceneState(objects=near.objects, grasped=True)
    assert [lift.phase(s) for s in (far, near, held)] == ["approach", "grasp", "lift"]
