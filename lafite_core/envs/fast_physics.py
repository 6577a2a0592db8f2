"""Fast physics: robosuite 1.5.2's Panda control step, computed without robosuite's per-sub-step Python.

A robosuite control step at 20 Hz runs 25 MuJoCo sub-steps, and in each one robosuite's Python
(operational-space controller with three ``pinv``, composite-controller and robot bookkeeping,
observables) costs about 14x MuJoCo's own physics. :class:`FastStepper` runs the same control step
and computes **exactly the same control law**, so trajectories equal stock robosuite's to
rounding (about 1e-15 m; the tests hold it to 1e-9):

Per sub-step, with the arm's state (Jacobians, mass matrix, joint positions and velocities) read
fresh after ``mj_step1`` -- except on the first sub-step after a reset, which uses the state
robosuite cached when it built the controller, as robosuite does::

    F = kp (x_goal - x) - kd v            T = kp e_rot(R_goal, R) - kd w
    Lambda = (J M^-1 J^T)^-1   for J = J_full, J_pos, J_rot
    N = I - M^-1 J_full^T Lambda_full J_full
    tau = J_pos^T Lambda_pos F + J_rot^T Lambda_rot T + qfrc_bias[arm]
          + N^T M (kp_null (q0 - q) - kd_null qdot)               (kp_null = 10, kd_null = 2 sqrt(10))
    ctrl[arm] = clip(tau, actuator ctrlrange)

with the goal set on the first sub-step of each control step (``x_goal`` = hand position +
0.05 clip(a[0:3]) in the robot-base frame, ``R_goal`` = hand orientation then: OSC_POSITION holds
the orientation), ``q0`` the joint position when robosuite built the controller, and the gripper's
GRIP controller unchanged (``current_action`` += +-0.2 sign(a[3]) per step). Observables are sampled
on the sub-steps robosuite samples them (the last one, with the default rates), from the same
sensors. What is skipped is only work whose result nothing reads: robosuite's per-policy-step
history buffers (``robot.recent_qpos``, ``recent_ee_*``) are not updated under fast physics.

The matrix work runs in a numba kernel (:mod:`lafite_core.envs.fast_kernels`; compiled once,
cached under ``NUMBA_CACHE_DIR``, which Lafite points at ``~/.cache/lafite/numba`` unless set).
Anything the kernel does not reproduce (another controller, interpolation, variable impedance,
absolute or world-frame input, a renderer, observation delays) is refused at build time by
:func:`unsupported_reason`, and :class:`~lafite_core.envs.panda_env.PandaTaskEnv` then falls
back to stock stepping and logs why.
robosuite's private fields are read here, so the version is pinned: :data:`ROBOSUITE_VERSION`.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from lafite_core.envs.fast_kernels import osc_position_torques, read_arm_state, set_numba_cache_dir

__all__ = ["ROBOSUITE_VERSION", "FastStepper", "osc_position_torques", "set_numba_cache_dir", "unsupported_reason"]

ROBOSUITE_VERSION = "1.5.2"
"""The robosuite release whose control law :class:`FastStepper` reproduces."""


def unsupported_reason(env: Any) -> str | None:
    """Why :class:`FastStepper` cannot reproduce this robosuite env, or ``None`` when it can."""
    import robosuite
    from robosuite.controllers.composite.composite_controller import CompositeController
    from robosuite.controllers.parts.arm.osc import OperationalSpaceController
    from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
    from robosuite.utils.observables import NO_DELAY

    if robosuite.__version__ != ROBOSUITE_VERSION:
        return f"fast physics reproduces robosuite {ROBOSUITE_VERSION}; robosuite {robosuite.__version__} is installed"
    if not env.lite_physics:
        return "lite_physics=False (robosuite's legacy forward/step order)"
    if getattr(env, "has_renderer", False) or env.viewer is not None:
        return "an on-screen renderer is attached"
    if len(env.robots) != 1 or type(env.robots[0].composite_controller) is not CompositeController:
        return "only one robot with robosuite's BASIC composite controller is supported"
    robot = env.robots[0]
    parts = robot.composite_controller.part_controllers
    if list(parts) != ["right", "right_gripper"]:
        return f"controller parts {list(parts)} (expected ['right', 'right_gripper'])"
    arm, grip = parts["right"], parts["right_gripper"]
    if type(arm) is not OperationalSpaceController:
        return f"arm controller {type(arm).__name__} (only OSC_POSITION is reproduced)"
    checks = {
        "control_ori": (arm.use_ori, False),
        "impedance_mode": (arm.impedance_mode, "fixed"),
        "input_type": (arm.input_type, "delta"),
        "input_ref_frame": (arm.input_ref_frame, "base"),
        "uncouple_pos_ori": (arm.uncoupling, True),
        "goal_update_mode": (arm._goal_update_mode, "achieved"),
        "interpolation": (arm.interpolator_pos is None and arm.interpolator_ori is None, True),
        "position_limits": (arm.position_limits is None, True),
        "orientation_limits": (not np.array(arm.orientation_limits).any(), True),
    }
    for key, (got, want) in checks.items():
        if got != want:
            return f"arm controller option {key}={got!r} (fast physics supports {want!r} only)"
    if type(grip) is not SimpleGripController or grip.interpolator is not None or not grip.use_action_scaling:
        return "gripper controller other than GRIP without interpolation"
    m = env.sim.model._model
    center = env.sim.model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")
    if m.body_weldid[m.site_bodyid[center]] != 0:
        return "the robot base moves (mobile base)"
    for name, obs in env._observables.items():
        if obs._delayer is not NO_DELAY:
            return f"observable {name!r} has a sampling delay"
    return None


class FastStepper:
    """Steps one robosuite Panda env with the fast control loop (see the module docstring).

    Build it after every ``env.reset()`` (robosuite rebuilds its controllers there, and a hard
    reset rebuilds the whole simulation): it takes the controller's cached state, gains and
    limits from the freshly built robosuite objects.

    Args:
        env: a robosuite manipulation env for which :func:`unsupported_reason` is ``None``.
    """

    def __init__(self, env: Any) -> None:
        self.env = env
        robot = env.robots[0]
        parts = robot.composite_controller.part_controllers
        self.arm, self.grip = parts["right"], parts["right_gripper"]
        self.gripper = robot.gripper["right"]
        sim = env.sim
        self.m, self.d = sim.model._model, sim.data._data
        d = self.d
        arm = self.arm
        self.n_sub = int(env.control_timestep / env.model_timestep)
        self.sid = sim.model.site_name2id(arm.ref_name)
        self.center = sim.model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")
        self.dof = np.asarray(arm.qvel_index, dtype=np.int64)
        self.qpos_idx = np.asarray(arm.qpos_index, dtype=np.int64)
        arm_act = robot._ref_actuators_indexes_dict["right"]
        grip_act = robot._ref_actuators_indexes_dict["right_gripper"]
        self.arm_act = np.asarray(arm_act, dtype=np.int64)
        self.grip_act = np.asarray(grip_act, dtype=np.int64)
        self.lo = np.ascontiguousarray(sim.model.actuator_ctrlrange[arm_act, 0])
        self.hi = np.ascontiguousarray(sim.model.actuator_ctrlrange[arm_act, 1])
        self.grip_lo = sim.model.actuator_ctrlrange[grip_act, 0]
        self.grip_hi = sim.model.actuator_ctrlrange[grip_act, 1]
        self.kp = np.ascontiguousarray(arm.kp, dtype=np.float64)
        self.kd = np.ascontiguousarray(arm.kd, dtype=np.float64)
        self.q0 = np.ascontiguousarray(arm.initial_joint, dtype=np.float64)
        nv, n = self.m.nv, len(self.dof)
        # MuJoCo's arrays (views stay valid while this MjData lives)
        self.qpos, self.qvel, self.qM, self.qfrc_bias = d.qpos, d.qvel, d.qM, d.qfrc_bias
        self.site_xpos, self.site_xmat, self.ctrl = d.site_xpos, d.site_xmat, d.ctrl
        self.jac = np.zeros((6, nv))
        self.full_m = np.zeros((nv, nv))
        # the arm's state, starting from what robosuite cached when it built the controller
        self.x = np.array(arm.ref_pos, dtype=np.float64)
        self.r = np.array(arm.ref_ori_mat, dtype=np.float64)
        self.vel = np.concatenate([arm.ref_pos_vel, arm.ref_ori_vel]).astype(np.float64)
        self.jstate = np.ascontiguousarray(arm.J_full, dtype=np.float64)
        self.mass = np.ascontiguousarray(arm.mass_matrix, dtype=np.float64)
        self.q = np.array(arm.joint_pos, dtype=np.float64)
        self.qd = np.array(arm.joint_vel, dtype=np.float64)
        self._fresh = arm.new_update
        self.tau = np.zeros(n)
        self.goal_world_pos = np.zeros(3)
        self.goal_world_ori = np.eye(3)
        self.observables = list(env._observables.values())
        from robosuite.environments.base import MujocoEnv

        self._base_post_action = MujocoEnv._post_action
        # the robot base frame: welded to the world (unsupported_reason checks), so constant
        import robosuite.utils.transform_utils as T

        self.origin_pos = np.array(self.site_xpos[self.center])
        self.origin_ori = np.array(self.site_xmat[self.center].reshape(3, 3))
        self.origin_inv = T.pose_inv(T.make_pose(self.origin_pos, self.origin_ori))
        self.zero_rotation = T.quat2mat(T.axisangle2quat(np.zeros(3)))
        arm.origin_pos, arm.origin_ori = self.origin_pos, self.origin_ori

    def _update_state(self) -> None:
        if not self._fresh:
            self._fresh = True  # robosuite refreshes on every later sub-step
            return
        mujoco.mj_jacSite(self.m, self.d, self.jac[0:3], self.jac[3:6], self.sid)
        mujoco.mj_fullM(self.m, self.full_m, self.qM)
        read_arm_state(
            self.jac, self.qpos, self.qvel, self.full_m, self.site_xpos, self.site_xmat, self.sid, self.dof,
            self.qpos_idx, self.jstate, self.mass, self.vel, self.x, self.r, self.q, self.qd,
        )  # fmt: skip

    def _set_goal(self, action: np.ndarray) -> None:
        """The policy step: arm goal (as ``OperationalSpaceController.set_goal``) and gripper command.

        The arm goal is robosuite's ``compute_goal_pos``/``compute_goal_ori`` ("achieved" mode, base
        frame) with the same matrix products, minus the quaternion robosuite computes and discards.
        """
        arm = self.arm
        pose = np.eye(4)
        pose[:3, 3] = self.x
        goal_pos = np.dot(self.origin_inv, pose)[:3, 3] + arm.scale_action(action[0:3])
        pose = np.zeros((4, 4))
        pose[:3, :3] = self.r
        pose[:3, 3] = self.x
        pose[3, 3] = 1.0
        goal_ori = np.dot(self.zero_rotation, np.dot(self.origin_inv, pose)[:3, :3])
        arm.goal_pos, arm.goal_ori = goal_pos, goal_ori
        # the goal in world coordinates, as run_controller computes it from the base frame
        self.goal_world_pos = self.origin_pos + np.dot(self.origin_ori, goal_pos)
        self.goal_world_ori = np.ascontiguousarray(np.dot(self.origin_ori, goal_ori))
        grip = self.grip
        grip.goal_qvel = grip.scale_action(self.gripper.format_action(action[3:4]))
        bias = 0.5 * (grip.actuator_max + grip.actuator_min)
        weight = 0.5 * (grip.actuator_max - grip.actuator_min)
        self.ctrl[self.grip_act] = np.clip(bias + weight * grip.goal_qvel, self.grip_lo, self.grip_hi)

    def _sample_plan(self) -> tuple[list[int], float, bool] | None:
        """Sub-steps on which the observables sample this step, and their clock after it.

        This is robosuite's ``Observable.update`` run on the clock alone. All observables share
        one clock with the default settings; ``None`` when they do not (then robosuite's own
        update runs on every sub-step).
        """
        enabled = [o for o in self.observables if o._enabled]
        if not enabled:
            return [], 0.0, False
        o = enabled[0]
        clock = (o._sampling_timestep, o._time_since_last_sample, o._sampled, o._current_delay)
        for other in enabled[1:]:
            if (other._sampling_timestep, other._time_since_last_sample, other._sampled, other._current_delay) != clock:
                return None
        period, t, sampled, delay = clock
        dt = self.env.model_timestep
        plan = []
        for i in range(self.n_sub):
            t += dt
            if not sampled and period - delay >= t:
                plan.append(i)
                sampled = True
            if t >= period:
                if not sampled:
                    plan.append(i)
                t %= period
                sampled = False
        return plan, t, sampled

    def _sample(self) -> None:
        """Every enabled observable reads its sensor now (the sampling branch of ``Observable.update``)."""
        cache = self.env._obs_cache
        for obs in self.observables:
            if obs._enabled:
                value = np.array(obs._filter(obs._corrupter(obs._sensor(cache))))
                obs._current_observed_value = value[0] if len(value.shape) == 1 and value.shape[0] == 1 else value
                cache[obs.name] = np.array(obs._current_observed_value)
                obs._current_delay = obs._delayer()

    def step(self, action: np.ndarray, reward: bool = True) -> tuple[dict, float, bool, dict]:
        """One control step, with robosuite's ``env.step(action)`` semantics and return value.

        ``reward=False`` skips robosuite's reward (its success check), for a caller that
        computes its own (:class:`~lafite_core.envs.panda_env.PandaTaskEnv` does); the reward is then 0.
        Only base robosuite's ``_post_action`` (reward, then ``done``) is reproduced that way.
        """
        env = self.env
        if env.done:
            raise ValueError("executing action in terminated episode")
        env.timestep += 1
        clock = self._sample_plan()
        plan = None if clock is None else clock[0]
        m, d = self.m, self.d
        for i in range(self.n_sub):
            mujoco.mj_step1(m, d)
            self._update_state()
            if i == 0:
                self._set_goal(action)
            osc_position_torques(
                self.x, self.r, self.vel, self.jstate, self.mass, self.q, self.qd, self.q0, self.goal_world_pos,
                self.goal_world_ori, self.kp, self.kd, self.qfrc_bias[self.dof], self.lo, self.hi, self.tau,
            )  # fmt: skip
            self.ctrl[self.arm_act] = self.tau
            mujoco.mj_step2(m, d)
            if plan is None:
                env._update_observables()
            elif i in plan:
                self._sample()
        if clock is not None:
            for obs in self.observables:
                if obs._enabled:
                    obs._time_since_last_sample, obs._sampled = clock[1], clock[2]
        self.arm.new_update = True
        env.cur_time += env.control_timestep
        if reward or type(env)._post_action is not self._base_post_action:
            r, done, info = env._post_action(action)
        else:
            env.done = (env.timestep >= env.horizon) and not env.ignore_done
            r, done, info = 0.0, env.done, {}
        return env._get_observations(), r, done, info
