"""A gymnasium environment for each Lafite task on robosuite's Panda robot.

4-D action (dx, dy, dz in [-1, 1], about +-5 cm per step, and the gripper: -1 open, +1 close),
low-dimensional float32 observations (robosuite's ``object-state`` + ``robot0_proprio-state``),
reward ``success_reward`` on the step that solves the task, which also terminates the episode,
and truncation at ``horizon`` steps. Every step's ``info["scene"]`` is the :class:`SceneState`
a teacher may see.

Example:
    >>> import gymnasium as gym, lafite_core
    >>> env = gym.make("lafite/PandaLift-v0")        # doctest: +SKIP
    >>> obs, info = env.reset(seed=0)                # doctest: +SKIP
    >>> info["scene"].distance("gripper", "cube")    # doctest: +SKIP
    0.167...
"""

from __future__ import annotations

import logging
import sys
import types
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from lafite_core.envs.tasks import BUILTIN_TASKS, SceneFn, TaskSpec, builtin_task
from lafite_core.values import SceneState

log = logging.getLogger("lafite.panda_env")


def import_robosuite() -> Any:
    """Import robosuite quietly (no warnings about private macros, no numba cache in site-packages)."""
    if "robosuite" not in sys.modules:
        from lafite_core.envs.fast_physics import set_numba_cache_dir

        set_numba_cache_dir()
        macros = types.ModuleType("robosuite.macros_private")
        macros.CONSOLE_LOGGING_LEVEL = "ERROR"  # type: ignore[attr-defined]
        macros.ENABLE_NUMBA = False  # type: ignore[attr-defined]
        sys.modules.setdefault("robosuite.macros_private", macros)
    import robosuite

    return robosuite


def _controller_config(robosuite: Any) -> dict:
    from robosuite.controllers import load_composite_controller_config, load_part_controller_config

    cfg = load_composite_controller_config(robot="Panda")
    arm = load_part_controller_config(default_controller="OSC_POSITION")
    arm["gripper"] = {"type": "GRIP"}
    cfg["body_parts"]["right"] = arm
    return cfg


def _pos(x: Any) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


PHYSICS = ("fast", "robosuite")
"""Valid ``physics`` values (``env.physics``; see :mod:`lafite_core.envs.fast_physics`)."""


def _checked_options(
    task: str | TaskSpec, horizon: int | None, physics: str, render_mode: str | None
) -> tuple[TaskSpec, SceneFn, int]:
    """:class:`PandaTaskEnv`'s options checked: the task's spec, its scene function and the horizon
    (default: the task's)."""
    if isinstance(task, str):
        task = builtin_task(task)
    if task.scene is None:
        raise ValueError(
            f"task {task.name!r} has no scene function: set TaskSpec.scene to a function of the robosuite env "
            "returning (objects, grasped, measures) (see lafite_core/envs/scenes.py)"
        )
    horizon = task.horizon if horizon is None else horizon
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1; received {horizon}")
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {list(PHYSICS)}; received {physics!r}")
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array'; received {render_mode!r}")
    return task, task.scene, horizon


def _frame_renderer(camera: str, width: int, height: int) -> Any:
    """The offscreen renderer of ``render_mode="rgb_array"``."""
    from lafite_core.envs.render import FrameRenderer, choose_gl

    choose_gl()  # before robosuite imports mujoco in this process
    return FrameRenderer(camera, width, height)


def _make_robosuite_env(task: TaskSpec, control_freq: int, horizon: int) -> Any:
    """The task's robosuite env on the Panda, with Lafite's controller and no renderer of its own."""
    robosuite = import_robosuite()
    return robosuite.make(
        task.robosuite_env,
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        reward_shaping=False,
        control_freq=control_freq,
        horizon=horizon,
        ignore_done=True,
        hard_reset=False,
        controller_configs=_controller_config(robosuite),
        **task.robosuite_kwargs,
    )


class PandaTaskEnv(gym.Env[np.ndarray, np.ndarray]):
    """A Lafite task as a gymnasium environment (see the module docstring).

    Args:
        task: the name of a built-in task (``lift``, ``stack``, ``door``, ``pick_place_can``,
            ``nut_assembly_square``) or any :class:`TaskSpec` with a ``scene`` function (a plugin's:
            :func:`lafite_core.plugins.get_task`, or ``gymnasium.make(task.env_id)`` once the plugins
            are collected).
        success_reward: reward on the step that solves the task.
        horizon: steps before truncation (default: the task's, :attr:`TaskSpec.horizon`).
        control_freq: controller frequency in Hz.
        physics: ``"fast"`` (default): Lafite's fast control loop, which computes robosuite 1.5.2's
            control law exactly (:mod:`lafite_core.envs.fast_physics`; a setup it cannot reproduce falls
            back to stock stepping with a logged reason, see :attr:`physics_fallback`);
            ``"robosuite"``: robosuite's own ``env.step``, the reference.

    Seeding: ``reset(seed=s)`` fixes the whole world -- object sizes (robosuite draws them when it
    builds the model, so a seeded reset rebuilds it), placements and robot noise -- so that equal
    seeds give equal worlds in any process. Unseeded resets continue the seeded stream.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str | TaskSpec = "lift",
        success_reward: float = 100.0,
        horizon: int | None = None,
        control_freq: int = 20,
        render_mode: str | None = None,
        physics: str = "fast",
        camera: str = "frontview",
        width: int = 256,
        height: int = 256,
    ) -> None:
        task, self._scene_fn, horizon = _checked_options(task, horizon, physics, render_mode)
        self.physics = physics
        self.physics_fallback: str | None = None
        """Why ``physics="fast"`` fell back to stock robosuite stepping (``None``: it did not)."""
        self._stepper: Any = None
        self.task = task
        self.success_reward = float(success_reward)
        self.horizon = int(horizon)
        self.render_mode = render_mode
        # the renderer first: it picks the GL backend before robosuite imports mujoco in this process
        self._frames: Any = _frame_renderer(camera, width, height) if render_mode == "rgb_array" else None
        self._env = _make_robosuite_env(task, control_freq, self.horizon)
        self._steps = 0
        self._episode_steps = self.horizon
        self._gripper_cmd = -1.0
        raw = self._env.reset()
        self._attach_stepper()
        dim = self._flatten(raw).shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._last_raw = raw

    def _attach_stepper(self) -> None:
        """(Re)build the fast stepper: robosuite rebuilds its controllers at every reset."""
        if self.physics != "fast":
            return
        from lafite_core.envs import fast_physics

        if self.physics_fallback is None:
            reason = fast_physics.unsupported_reason(self._env)
            if reason is not None:
                self.physics_fallback = reason
                log.warning(
                    "task %s: physics 'fast' falls back to stock robosuite stepping: %s", self.task.name, reason
                )
        self._stepper = None if self.physics_fallback else fast_physics.FastStepper(self._env)

    def _robosuite_step(self, action: np.ndarray) -> tuple[dict, float, bool, dict]:
        if self._stepper is not None:
            return self._stepper.step(action, reward=False)  # Lafite pays its own success reward
        return self._env.step(action)

    @staticmethod
    def _flatten(raw: dict) -> np.ndarray:
        return np.concatenate([raw["object-state"], raw["robot0_proprio-state"]]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options={"episode_steps": n}`` truncates this one after ``n`` steps."""
        super().reset(seed=seed)
        if seed is not None:
            # robosuite's samplers hold a reference to env.rng: reseed it in place, then rebuild
            # the model so that the object sizes it draws at build time come from this seed too.
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
            self._env.hard_reset = True
            try:
                raw = self._env.reset()
            finally:
                self._env.hard_reset = False
        else:
            raw = self._env.reset()
        self._attach_stepper()
        for _ in range(self.task.settle_steps):
            raw, _, _, _ = self._robosuite_step(np.array([0.0, 0.0, 0.0, -1.0]))
        self._steps = 0
        self._episode_steps = self.horizon
        if options and "episode_steps" in options:
            n = options["episode_steps"]
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= self.horizon:
                raise ValueError(f"options['episode_steps'] must be an integer in [1, {self.horizon}]; received {n!r}")
            self._episode_steps = n
        self._gripper_cmd = -1.0
        self._last_raw = raw
        scene = self.scene()
        return self._flatten(raw), {"scene": scene, "success": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        self._gripper_cmd = float(a[3])
        raw, _, _, _ = self._robosuite_step(a)
        self._last_raw = raw
        self._steps += 1
        scene = self.scene()
        terminated = scene.success
        truncated = (not terminated) and self._steps >= self._episode_steps
        reward = self.success_reward if terminated else 0.0
        return self._flatten(raw), reward, terminated, truncated, {"scene": scene, "success": terminated}

    def scene(self) -> SceneState:
        """The current :class:`SceneState` (privileged positions, grasp, success)."""
        env = self._env
        objects, grasped, measures = self._scene_fn(env)
        objects = {"gripper": _pos(env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]), **objects}
        q = self._last_raw["robot0_gripper_qpos"]
        return SceneState(
            objects=objects,
            gripper_opening=float(q[0] - q[1]),
            gripper_closed=self._gripper_cmd > 0,
            grasped=bool(grasped),
            success=bool(env._check_success()),
            measures=measures,
            step=self._steps,
        )

    def render(self) -> np.ndarray | None:
        """The current frame (``height x width x 3`` uint8) from ``camera``, with ``render_mode="rgb_array"``."""
        if self._frames is None:
            return None
        return self._frames(self._env.sim)

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()
        self._env.close()


def register_gym_envs(tasks: Iterable[TaskSpec] | None = None) -> None:
    """Register tasks with gymnasium under their ``env_id`` (default: the built-in ones).

    Plugin tasks are registered when the plugins are collected (``collect_registry``: ``lafite
    train``, ``lafite plugins``, :func:`~lafite_core.plugins.get_task` of a plugin's name), or by
    the plugin itself at import (``register_gym_envs([MY_TASK])``, as
    ``examples/lafite-plugin-task`` does), so ``gymnasium.make(task.env_id)`` works for them too.
    An id already registered is left alone. ``max_episode_steps`` is the task's horizon.
    A built-in task is registered by name; any other by its spec (it may come from a plugin
    object that no entry point loads).
    """
    for task in BUILTIN_TASKS.values() if tasks is None else tasks:
        if task.env_id not in gym.registry:
            gym.register(
                id=task.env_id,
                entry_point="lafite_core.envs.panda_env:PandaTaskEnv",
                kwargs={"task": task.name if BUILTIN_TASKS.get(task.name) is task else task},
                max_episode_steps=task.horizon,
                disable_env_checker=True,
            )
