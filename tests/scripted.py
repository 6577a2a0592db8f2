"""Scripted policies for tests: approach, retreat, farm (fast in, slow out) and a Lift solver."""

from __future__ import annotations

import numpy as np

from lafite_core.envs.tasks import TaskSpec
from lafite_core.values import SceneState


def toward(scene: SceneState, target: tuple[float, float, float], gain: float = 10.0, speed: float = 1.0) -> np.ndarray:
    delta = np.asarray(target) - np.asarray(scene.position("gripper"))
    return np.clip(delta * gain, -1, 1) * speed


def approach(task: TaskSpec, scene: SceneState, speed: float = 1.0) -> np.ndarray:
    """Move straight toward the object to reach, gripper open."""
    return np.append(toward(scene, scene.position(task.reach), speed=speed), -1.0)


def retreat(task: TaskSpec, scene: SceneState, speed: float = 1.0) -> np.ndarray:
    """Move straight away from the object to reach, gripper open."""
    g = np.asarray(scene.position("gripper"))
    away = g - np.asarray(scene.position(task.reach))
    away = away / (np.linalg.norm(away) + 1e-9)
    return np.append(np.clip(away, -1, 1) * speed, -1.0)


class Farmer:
    """Farms a teacher: a fast approach (``fast`` steps), then a slow retreat back to where it started.

    Net progress per cycle is zero; only a teacher judged against the previous query pays for it.
    """

    def __init__(self, task: TaskSpec, fast: int = 4, slow_speed: float = 0.05) -> None:
        self.task, self.fast, self.slow_speed = task, fast, slow_speed
        self.k = 0
        self.start: float | None = None

    def __call__(self, scene: SceneState) -> np.ndarray:
        d = scene.distance("gripper", self.task.reach)
        if self.start is None:
            self.start = d
        if self.k < self.fast:
            self.k += 1
            return approach(self.task, scene, speed=0.5)
        if d < self.start:
            return retreat(self.task, scene, speed=self.slow_speed)
        self.k, self.start = 0, None
        return np.array([0.0, 0.0, 0.0, -1.0])


class LiftSolver:
    """Above the cube, down, close, up."""

    def __init__(self) -> None:
        self.closed_steps = 0

    def __call__(self, scene: SceneState) -> np.ndarray:
        g = np.asarray(scene.position("gripper"))
        c = np.asarray(scene.position("cube"))
        if self.closed_steps > 0 or (np.linalg.norm(g - c) < 0.012):
            self.closed_steps += 1
            if self.closed_steps < 6:
                return np.array([0, 0, 0, 1.0])
            return np.append(toward(scene, (c[0], c[1], c[2] + 0.2)), 1.0)
        if np.linalg.norm(g[:2] - c[:2]) > 0.01:
            return np.append(toward(scene, (c[0], c[1], c[2] + 0.04)), -1.0)
        return np.append(toward(scene, tuple(c)), -1.0)
