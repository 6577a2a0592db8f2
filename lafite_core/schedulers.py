"""Query schedules: which envs the teacher is asked about at a step.

A scheduler sees the step and each env's state, never the teacher's answer, and returns one
boolean per env. The paper's schedule is :class:`EveryK` with ``k = 4``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from lafite_core.values import SceneState


@dataclass(frozen=True)
class ScheduleContext:
    """What a scheduler may look at when it decides.

    Attributes:
        step: global vector-env step (0-based, counts steps of all envs together once).
        episode_steps: per env, steps taken in its current episode, this step included.
        scenes: per env, the scene after this step (final scene when the episode ended).
        done: per env, whether the episode ended at this step.
    """

    step: int
    episode_steps: np.ndarray
    scenes: list[SceneState]
    done: np.ndarray


class Scheduler(Protocol):
    def select(self, ctx: ScheduleContext) -> np.ndarray:
        """Boolean array, one entry per env: ask the teacher about this env now."""
        ...


class EveryK:
    """Ask about each env every ``k`` steps of its episode (and at its last step).

    Example:
        >>> s = EveryK(num_envs=2, k=4)
        >>> ctx = ScheduleContext(step=3, episode_steps=np.array([4, 3]), scenes=[], done=np.array([False, True]))
        >>> s.select(ctx).tolist()
        [True, True]
    """

    def __init__(self, num_envs: int, k: int = 4, at_episode_end: bool = True) -> None:
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"feedback.schedule.k must be an integer >= 1; received {k!r}")
        self.k = k
        self.at_episode_end = bool(at_episode_end)

    def select(self, ctx: ScheduleContext) -> np.ndarray:
        ask = (ctx.episode_steps % self.k) == 0
        if self.at_episode_end:
            ask = ask | ctx.done
        return ask


def every_k(num_envs: int, options: dict[str, Any]) -> EveryK:
    unknown = set(options) - {"k", "at_episode_end"}
    if unknown:
        raise ValueError(
            f"feedback.schedule: unknown option(s) {sorted(unknown)} for every_k; valid: ['at_episode_end', 'k']"
        )
    return EveryK(num_envs, **options)
