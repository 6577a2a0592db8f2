from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lafite_core  # noqa: F401  (registers the gym ids)
from lafite_core.envs.tasks import BUILTIN_TASKS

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


def test_each_env_runs_to_its_tasks_horizon(envs):
    assert {n: e.horizon for n, e in envs.items()} == {n: t.horizon for n, t in BUILTIN_TASKS.items()}
    assert envs["pick_place_can"].horizon == envs["nut_assembly_square"].horizon == 200
    assert gym.spec("lafite/PandaNutAssemblySquare-v0").max_episode_steps == 200
    env = envs["pick_place_can"]
    env.reset(seed=0)
    for step in range(1, 201):
        _, _, term, trunc, _ = env.step(np.zeros(4, np.float32))
        assert not term and trunc == (step == 200), step


def test_unknown_task_lists_valid_names():
    from lafite_core.envs.panda_env import PandaTaskEnv

    with pytest.raises(ValueError, match=r"unknown built-in task 'lfit' \(built-in: \['door', 'lift'"):
        PandaTaskEnv("lfit")


def test_phases():
    from lafite_core.values import SceneState

    lift = BUILTIN_TASKS["lift"]
    far = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    near = SceneState(objects={"gripper": (0, 0, 0.84), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
    held = SceneState(objects=near.objects, grasped=True)
    assert [lift.phase(s) for s in (far, near, held)] == ["approach", "grasp", "lift"]


def bread_scene(env):
    """A plugin task's own scene function (here: built on the can task's, renamed)."""
    from lafite_core.envs import scenes

    objects, grasped, measures = scenes.pick_place_can(env)
    return {"bread": objects["can"], "goal": objects["goal"]}, grasped, measures


def _bread():
    """A plugin's task: the can task's rules on robosuite's PickPlaceBread, with its own scene function."""
    from dataclasses import replace

    return replace(
        BUILTIN_TASKS["pick_place_can"],
        name="pick_place_bread",
        env_id="lafitetest/PandaPickPlaceBread-v0",
        robosuite_env="PickPlaceBread",
        description="Pick up the bread and drop it into its compartment of the target bin.",
        objects=("bread", "goal"),
        reach="bread",
        carry="bread",
        scene=bread_scene,
    )


def test_plugin_task_gets_a_gym_id_and_runs():
    """A task from a plugin (a robosuite env Lafite does not ship) is a task like the built-in ones."""
    from lafite_core import hookimpl
    from lafite_core.plugins import collect_registry, make_plugin_manager, register_plugin

    task = _bread()

    class TaskPlugin:
        @hookimpl
        def register_tasks(self, register):
            register(task)

    pm = make_plugin_manager()
    register_plugin(pm, TaskPlugin(), "bread")
    try:
        reg = collect_registry(pm)
        assert reg.tasks["pick_place_bread"] is task and reg.owners[("tasks", "pick_place_bread")] == "bread"
        env = gym.make(task.env_id)
        assert env.spec.max_episode_steps == task.horizon == 200  # PickPlaceCan's, which the bread task copies
        obs, info = env.reset(seed=0)
        assert set(info["scene"].objects) == {"gripper", "bread", "goal"}
        assert env.unwrapped.physics == "fast" and env.unwrapped.physics_fallback is None
        before = info["scene"].distance("gripper", "bread")
        for _ in range(5):
            _, _, _, _, info = env.step(np.array([0, 0, -1, -1], np.float32))
        assert info["scene"].distance("gripper", "bread") != before and obs.shape == env.observation_space.shape
        env.close()
    finally:
        pm.unregister(name="bread")


def test_a_plugin_task_by_name(monkeypatch):
    """``lafite_core.plugins.get_task`` finds a plugin's task (the plugins are collected lazily, which
    gives it a gym id); ``PandaTaskEnv`` takes its spec, and a name only of a built-in task."""
    import gymnasium as gym

    from lafite_core import hookimpl, plugins
    from lafite_core.envs.panda_env import PandaTaskEnv
    from lafite_core.plugins import get_task

    task = _bread()

    class TaskPlugin:
        @hookimpl
        def register_tasks(self, register):
            register(task)

    made = []

    def make_plugin_manager(*args, **kwargs):
        pm = real(*args, **kwargs)
        plugins.register_plugin(pm, TaskPlugin(), "bread")
        made.append(pm)
        return pm

    real = plugins.make_plugin_manager
    monkeypatch.setattr(plugins, "make_plugin_manager", make_plugin_manager)
    assert get_task("lift") is BUILTIN_TASKS["lift"] and not made  # built-in names need no plugins
    assert get_task("pick_place_bread") is task and len(made) == 1
    assert gym.spec(task.env_id).kwargs["task"] == task  # gymnasium.make(task.env_id) builds it
    valid = r"valid tasks are \[.*'pick_place_bread', 'pick_place_can', 'stack'\]$"
    with pytest.raises(ValueError, match=rf"^unknown task 'bred'; {valid}"):
        get_task("bred")
    with pytest.raises(ValueError, match=r"unknown built-in task 'pick_place_bread' .*plugins.get_task\(name\)"):
        PandaTaskEnv("pick_place_bread")


def test_task_spec_checks_its_fields():
    lift = BUILTIN_TASKS["lift"]
    bad = [
        ({"reach": "cub"}, "reach 'cub' is not one of its objects ['cube', 'goal']"),
        ({"goal": None}, "carry and goal go together"),
        ({"carry": None, "goal": None}, "set carry and goal (an object to bring to a goal) or goal_measure"),
        ({"phases": ("approach", "grasp")}, "needs at least 3 names"),
        ({"objects": ("gripper", "cube", "goal")}, "objects must name the scene's objects besides 'gripper'"),
        ({"prompts": {"judge": "x"}}, "prompts has unknown kind(s) ['judge']"),
        ({"horizon": 0}, "horizon must be an integer number of steps >= 1; received 0"),
        ({"prompts": {"evaluator": "{task.reech}"}}, "prompts['evaluator'] has a bad placeholder (AttributeError"),
    ]
    for changes, message in bad:
        with pytest.raises(ValueError) as err:
            replace(lift, **changes)
        assert str(err.value).startswith("task 'lift': ") and message in str(err.value), changes


def test_a_task_brings_its_own_prompts():
    lift = replace(BUILTIN_TASKS["lift"], prompts={"evaluator": "Judge {task.reach} in phases {phases}.{{x}}"})
    assert lift.prompt("evaluator") == "Judge cube in phases approach, grasp, lift.{x}"
    assert lift.prompt("observer") == BUILTIN_TASKS["lift"].prompt("observer")  # generic when not given


def test_task_without_scene_function_names_the_fix():
    from dataclasses import replace

    from lafite_core.envs.panda_env import PandaTaskEnv

    with pytest.raises(ValueError, match=r"task 'pick_place_bread' has no scene function: set TaskSpec.scene"):
        PandaTaskEnv(replace(_bread(), scene=None))


@pytest.mark.parametrize("name", ["lift", "stack"])  # PickPlaceCan's can starts on its bin's floor
def test_objects_settling_after_the_reset_are_not_reported_as_a_fall(envs, name):
    """robosuite drops objects onto the table in the first steps: the scene text says so."""
    from lafite_core.feedback.describe import describe_transition
    from lafite_core.values import Transition

    env = envs[name]
    _, info = env.reset(seed=3)
    first = info["scene"]
    for _ in range(4):
        _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.3, -1.0], np.float32))  # up, away from the table
    text = describe_transition(env.task, Transition(first, info["scene"]))
    carry = env.task.carry
    line = next(ln for ln in text.splitlines() if ln.startswith(f"{carry} height"))
    drop = first.position(carry)[2] - info["scene"].position(carry)[2]
    assert 0.005 < drop < 0.015  # placed ~1 cm above the table
    assert "settled onto the table after the reset, nothing touching it" in line and "fell" not in line
    # the same drop later in an episode is a fall
    later = Transition(replace(first, step=8), replace(info["scene"], step=12))
    line = next(ln for ln in describe_transition(env.task, later).splitlines() if ln.startswith(f"{carry} height"))
    assert "(fell, 1.0 cm)" in line


def test_pick_place_can_goal_is_above_the_bin_walls(envs):
    """The release point: over the can's compartment, high enough that the 8 cm can clears the walls."""
    env = envs["pick_place_can"]
    _, info = env.reset(seed=0)
    scene, rs = info["scene"], env._env
    goal, target = scene.position("goal"), rs.target_bin_placements[rs.object_id]
    walls_top = rs.bin2_pos[2] + 0.10
    assert goal[:2] == pytest.approx(tuple(target[:2])) and goal[2] == scene.measures["clearance_z"]
    assert goal[2] - 0.04 >= walls_top + 0.015  # the can's bottom over the wall tops
    assert scene.measures["can_top_z"] == pytest.approx(scene.position("can")[2] + 0.04, abs=0.003)  # standing


def test_closed_fingers_on_the_can_lid_are_no_grasp(envs):
    """robosuite's contact test passes for closed fingertips pressed on the can's lid; the scene's does not."""
    env = envs["pick_place_can"]
    _, info = env.reset(seed=0)
    scene = info["scene"]
    can = np.asarray(scene.position("can"))
    for target, steps in ((can + [0, 0, 0.09], 30), (can, 25)):
        for _ in range(steps):
            delta = target - np.asarray(scene.position("gripper"))
            _, _, _, _, info = env.step(np.append(np.clip(delta * 20, -1, 1), 1.0).astype(np.float32))
            scene = info["scene"]
    rs = env._env
    assert rs._check_grasp(gripper=rs.robots[0].gripper["right"], object_geoms=rs.objects[rs.object_id])
    assert scene.position("gripper")[2] > scene.measures["can_top_z"] - 0.01 and not scene.grasped  # at the lid
