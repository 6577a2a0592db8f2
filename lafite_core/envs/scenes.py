"""Scene extraction: what a teacher may see of each built-in task, read from its robosuite env.

A task's ``scene`` function takes the robosuite env and returns ``(objects, grasped, measures)``:
named object positions (besides the gripper, which :class:`~lafite_core.envs.panda_env.PandaTaskEnv`
adds), whether the gripper holds the object to carry, and task measures such as a door angle.
Nothing here imports robosuite; a plugin task supplies its own function the same way, and may
use the helpers :func:`body_position`, :func:`site_position` and :func:`is_grasped`
(``examples/lafite-plugin-task`` does).
"""

from __future__ import annotations

from typing import Any

CLEARANCE = "clearance_z"
"""``SceneState.measures`` key: the height (world z, m) at which the carried object clears the
obstacles between it and its goal (PickPlaceCan: the bin walls; Stack: cubeB; NutAssemblySquare:
the peg). A scene that reports it makes ``TaskSpec.carry_distance`` the way over them."""


def _pos(x: Any) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


def _gripper(env: Any) -> Any:
    return env.robots[0].gripper["right"]


def body_position(env: Any, body: int | str) -> tuple[float, float, float]:
    """World position (m) of a MuJoCo body of ``env``, by id or name."""
    if isinstance(body, str):
        body = env.sim.model.body_name2id(body)
    return _pos(env.sim.data.body_xpos[body])


def site_position(env: Any, site: int | str) -> tuple[float, float, float]:
    """World position (m) of a MuJoCo site of ``env``, by id or name."""
    if isinstance(site, str):
        site = env.sim.model.site_name2id(site)
    return _pos(env.sim.data.site_xpos[site])


def is_grasped(env: Any, obj: Any) -> bool:
    """Whether the Panda's fingers hold ``obj`` (a robosuite object, or its geoms), robosuite's test."""
    return bool(env._check_grasp(gripper=_gripper(env), object_geoms=obj))


def lift(env: Any) -> tuple[dict, bool, dict]:
    cube = _pos(env.sim.data.body_xpos[env.cube_body_id])
    table_z = float(env.model.mujoco_arena.table_offset[2])
    goal = (cube[0], cube[1], table_z + 0.10)
    return {"cube": cube, "goal": goal}, env._check_grasp(gripper=_gripper(env), object_geoms=env.cube), {}


STACK_CLEARANCE = 0.03
"""Metres above the goal (cubeA resting on cubeB) at which cubeA's bottom clears cubeB's top by 3 cm."""


def stack(env: Any) -> tuple[dict, bool, dict]:
    """The cubes, the goal (cubeA's centre resting on cubeB) and ``clearance_z``.

    ``clearance_z`` is where cubeA is carried over cubeB (the rule oracle measures the carry
    over it): the straight line from the table to the goal runs into cubeB's side.
    """
    a = _pos(env.sim.data.body_xpos[env.cubeA_body_id])
    b = _pos(env.sim.data.body_xpos[env.cubeB_body_id])
    goal = (b[0], b[1], b[2] + 0.045)  # cubeB's half-size 2.5 cm plus cubeA's 2 cm
    grasped = env._check_grasp(gripper=_gripper(env), object_geoms=env.cubeA)
    return {"cubeA": a, "cubeB": b, "goal": goal}, grasped, {CLEARANCE: goal[2] + STACK_CLEARANCE}


def door(env: Any) -> tuple[dict, bool, dict]:
    handle = _pos(env.sim.data.site_xpos[env.door_handle_site_id])
    door = _pos(env.sim.data.body_xpos[env.object_body_ids["door"]])
    angle = float(env.sim.data.qpos[env.hinge_qpos_addr])
    return {"handle": handle, "door": door}, False, {"door_angle": angle}


BIN_WALL = 0.10
"""Height (m) of robosuite's PickPlace bin walls above ``bin2_pos`` (z 0.80 to 0.90)."""
CAN_CLEARANCE = BIN_WALL + 0.06
"""Where the can's centre travels and is released: 6 cm above the wall tops (the can is 8 cm
tall, so its bottom clears them by 2 cm); dropped there over its compartment, it lands inside."""

GRASP_DEPTH = 0.01
"""Metres the grip site must be below the can's top for robosuite's grasp test to count."""


def pick_place_can(env: Any) -> tuple[dict, bool, dict]:
    """The can (its centre), the goal, ``clearance_z`` and ``can_top_z``.

    The goal is the release point above the can's compartment at ``clearance_z``, the height at
    which the can clears the bin walls. A goal down in the compartment (the can's centre at the
    walls' top) put the straight line to it through the walls: carried along it, the can stuck
    at the first wall with the oracle saying "no progress" (lifting barely shortens a straight
    line 0.5 m long) or slipped out of the fingers. ``can_top_z`` is the height of the can's
    highest point (0.90 standing, ~0.87 lying on its side). The rule oracle measures the carry as
    up to ``clearance_z`` plus across, wants the gripper to come down onto the can from above
    ``can_top_z`` and calls knocking it over bad (docs/teachers.md, "PickPlaceCan").
    """
    obj = env.objects[env.object_id]
    can = _pos(env.sim.data.body_xpos[env.obj_body_id[obj.name]])
    target = env.target_bin_placements[env.object_id]
    clearance = float(env.bin2_pos[2]) + CAN_CLEARANCE
    goal = (float(target[0]), float(target[1]), clearance)
    top = _cylinder_top(env, obj)
    # robosuite's test also passes for closed fingertips pressed on the can's lid (the grip site
    # 0.3 cm above it, the can stays put); held, the site is ~3 cm below the lid
    site = float(env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]][2])
    grasped = bool(env._check_grasp(gripper=_gripper(env), object_geoms=obj)) and site < top - GRASP_DEPTH
    return {"can": can, "goal": goal}, grasped, {CLEARANCE: clearance, "can_top_z": top}


def _cylinder_top(env: Any, obj: Any) -> float:
    """World height of the highest point of ``obj``'s first geom, a cylinder (robosuite's can)."""
    geom = env.sim.model.geom_name2id(obj.contact_geoms[0])
    radius, half_height = (float(x) for x in env.sim.model.geom_size[geom][[0, 2]])
    axis_z = min(1.0, abs(float(env.sim.data.geom_xmat[geom][8])))  # the cylinder axis' vertical part
    centre = float(env.sim.data.geom_xpos[geom][2])
    return centre + half_height * axis_z + radius * (1.0 - axis_z**2) ** 0.5


NUT_CLEARANCE = 0.03
"""Metres by which the carried nut's bottom clears the square peg's top at ``clearance_z``."""
NUT_HALF_THICKNESS = 0.01
"""Half the thickness of robosuite's square nut (m)."""


def nut_assembly_square(env: Any) -> tuple[dict, bool, dict]:
    """The nut's handle and centre, the goal (the nut around the peg's foot) and ``clearance_z``.

    ``clearance_z`` is where the nut's centre is carried over the peg (13 cm tall; the rule
    oracle measures the carry over the peg and down it): the straight line from the table to
    the goal runs into the peg.
    """
    nut_obj = env.nuts[env.nut_id]
    nut = _pos(env.sim.data.body_xpos[env.obj_body_id[nut_obj.name]])
    handle = _pos(env.sim.data.site_xpos[env.sim.model.site_name2id(nut_obj.important_sites["handle"])])
    peg = env.sim.data.body_xpos[env.peg1_body_id]
    goal = (float(peg[0]), float(peg[1]), float(env.table_offset[2]) + 0.04)
    geom = env.sim.model.body_geomadr[env.peg1_body_id]  # the peg's box
    peg_top = float(env.sim.data.geom_xpos[geom][2] + env.sim.model.geom_size[geom][2])
    grasped = env._check_grasp(gripper=_gripper(env), object_geoms=nut_obj)
    clearance = peg_top + NUT_HALF_THICKNESS + NUT_CLEARANCE
    return {"nut_handle": handle, "nut": nut, "goal": goal}, grasped, {CLEARANCE: clearance}
