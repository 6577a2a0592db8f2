"""nut_assembly_round: robosuite's NutAssemblyRound as a Lafite task, from a plugin.

Lafite ships NutAssemblySquare; this package adds its round sibling the way any third party
would: a :class:`~lafite_core.TaskSpec` (objects, the geometry the oracle's rules use, phases,
its own evaluator prompt), a scene function that reads what a teacher may see from the
robosuite env, and the ``register_tasks`` hook. Once installed::

    lafite plugins                                   # nut_round   active   tasks: nut_assembly_round
    lafite train configs/lift_oracle.yaml --set task=nut_assembly_round
    python -c "import gymnasium as gym; gym.make('lafite_plugin_task:nut_round/PandaNutAssemblyRound-v0')"

The rule oracle, the LLM teachers, the scene text, the fast physics and seeded worlds apply to
it as to the built-in tasks: all they read is the spec and the scene.
"""

from __future__ import annotations

from typing import Any

from lafite_core import TaskSpec, hookimpl, register_gym_envs, scenes

ENV_ID = "nut_round/PandaNutAssemblyRound-v0"


def nut_round_scene(env: Any) -> tuple[dict[str, Any], bool, dict[str, float]]:
    """What a teacher may see of robosuite's NutAssemblyRound: ``(objects, grasped, measures)``.

    ``env`` is the robosuite env. The gripper's position is added by Lafite; the goal is a point
    on the round peg (peg2) low enough for robosuite's success test (the nut within 3 cm of the
    peg's axis and under table + 5 cm, the gripper let go).
    """
    nut = env.nuts[env.nut_id]  # NutAssemblyRound keeps only the round nut in play
    peg = scenes.body_position(env, env.peg2_body_id)
    objects = {
        "nut_handle": scenes.site_position(env, nut.important_sites["handle"]),
        "nut": scenes.body_position(env, env.obj_body_id[nut.name]),
        "goal": (peg[0], peg[1], float(env.table_offset[2]) + 0.04),
    }
    return objects, scenes.is_grasped(env, nut), {}


EVALUATOR = """You are the motion evaluator. The task has these phases, in order: {phases}.
Infer the phase from the scene, then judge only the latest motion:
- approach: a good move brings the gripper closer to the {task.reach} (the handle, not the ring); moving away is bad.
{grasp_rule}
{goal_rule}
- place: the ring must come down around the round peg; lowering it beside the peg is a bad move.
- losing the grasp before the goal is always a bad move; solving the task is always a good move.
Answer with exactly one of the two phrases "good move" or "bad move"."""

NUT_ROUND = TaskSpec(
    name="nut_assembly_round",
    env_id=ENV_ID,
    robosuite_env="NutAssemblyRound",
    description="Grasp the round nut by its handle and fit it onto the round peg.",
    objects=("nut_handle", "nut", "goal"),
    reach="nut_handle",  # where the gripper must go and close
    carry="nut",  # what must reach the goal
    goal="goal",
    grasp=True,
    release=True,  # let go over the peg: robosuite's success needs the gripper away
    phases=("approach", "grasp", "transport", "place"),
    settle_steps=4,  # robosuite drops the nut ~6 cm onto the table at every reset
    scene=nut_round_scene,
    prompts={"evaluator": EVALUATOR},  # the observer prompt stays the generic one
)


@hookimpl
def register_tasks(register):
    register(NUT_ROUND)


register_gym_envs([NUT_ROUND])  # gymnasium.make(ENV_ID) once this module is imported
