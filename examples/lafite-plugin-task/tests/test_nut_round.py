"""The plugin's task, as Lafite sees it once the package is installed."""

import gymnasium as gym
import numpy as np
from lafite_plugin_task import ENV_ID, NUT_ROUND

from lafite_core import PandaTaskEnv, SceneState, Transition, collect_registry, make_plugin_manager
from lafite_rule_oracle.oracle import judge_transition


def scene(gripper, nut=(0.0, 0.1, 0.83), grasped=False, closed=False):
    handle = (nut[0], nut[1] - 0.05, nut[2])
    return SceneState(
        objects={"gripper": gripper, "nut_handle": handle, "nut": nut, "goal": (0.23, -0.1, 0.86)},
        grasped=grasped,
        gripper_closed=closed,
    )


def test_registered_with_its_plugin():
    reg = collect_registry(make_plugin_manager())
    assert reg.tasks["nut_assembly_round"] is NUT_ROUND and reg.owners[("tasks", "nut_assembly_round")] == "nut_round"


def test_the_rule_oracle_judges_it():
    far, nearer = scene((0.0, 0.0, 1.0)), scene((0.0, 0.0, 0.95))
    assert judge_transition(NUT_ROUND, Transition(far, nearer))[0] == 1
    assert judge_transition(NUT_ROUND, Transition(nearer, far))[0] == -1
    at = scene((0.0, 0.05, 0.835))
    assert NUT_ROUND.phase(at) == "grasp"
    assert judge_transition(NUT_ROUND, Transition(at, scene((0.0, 0.05, 0.835), grasped=True, closed=True))) == (
        1,
        "grasped nut_handle",
    )
    held = scene((0.0, 0.05, 0.9), nut=(0.0, 0.1, 0.9), grasped=True, closed=True)
    closer = scene((0.1, 0.0, 0.9), nut=(0.1, 0.05, 0.9), grasped=True, closed=True)
    assert NUT_ROUND.phase(held) == "transport"
    assert judge_transition(NUT_ROUND, Transition(held, closer))[0] == 1
    assert judge_transition(NUT_ROUND, Transition(held, scene((0.0, 0.05, 0.83))))[1] == "lost the grasp of nut_handle"


def test_its_own_evaluator_prompt():
    text = NUT_ROUND.prompt("evaluator")
    assert "round peg" in text and "approach, grasp, transport, place" in text and "{" not in text
    assert "nut_handle, nut, goal" in NUT_ROUND.prompt("observer")  # the generic observer, filled in


def test_gym_id_and_env_by_name():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 100
    obs, info = env.reset(seed=0)
    s = info["scene"]
    assert set(s.objects) == {"gripper", "nut_handle", "nut", "goal"} and obs.shape == env.observation_space.shape
    assert env.unwrapped.physics_fallback is None  # Lafite's fast physics runs it
    assert abs(s.position("nut")[2] - 0.83) < 0.005  # settled on the table by the reset
    for _ in range(3):
        obs, reward, term, trunc, info = env.step(np.array([0.0, 0.0, -1.0, -1.0], np.float32))
    assert info["scene"].position("gripper")[2] < s.position("gripper")[2] and not term
    env.close()
    from lafite_core import get_task

    by_name = PandaTaskEnv(get_task("nut_assembly_round"), horizon=5)  # any registered task, by its name
    assert by_name.task is NUT_ROUND
    by_name.close()
