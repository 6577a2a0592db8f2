""":class:`StepResult`: one step of :class:`~lafite_core.envs.vector_env.PandaVectorEnv`, its Gymnasium
dict-of-arrays ``infos`` read back as the per-env lists that the feedback loop reads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lafite_core.values import SceneState


@dataclass
class StepResult:
    """One vector step as per-env lists, the way the feedback loop reads it (see :meth:`from_infos`)."""

    obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    scenes: list[SceneState]
    """Scene after the step; for an env that just ended, the final scene of that episode."""
    reset_scenes: list[SceneState | None]
    """For an env that just ended, the first scene of its next episode; otherwise ``None``."""
    crashed: np.ndarray | None = None
    """Per env, whether its worker crashed at this step (the episode is then reported truncated,
    with reward 0 and its last known scene as the final scene)."""
    frames: list[np.ndarray | None] | None = None
    """With rendering on (``env_kwargs`` ``render_mode="rgb_array"``): each env's camera frame
    after the step (an ending episode's final frame; ``None`` for a crashed env). Else ``None``."""
    reset_frames: list[np.ndarray | None] | None = None
    """With rendering on: for an env that just ended, the first frame of its next episode."""

    @classmethod
    def from_infos(
        cls,
        obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        infos: dict[str, Any],
    ) -> StepResult:
        """What :meth:`PandaVectorEnv.step` returned, with the scenes (and frames) of ``infos`` as lists.

        Example:
            >>> res = StepResult.from_infos(*venv.step(actions))  # doctest: +SKIP
        """
        done = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        final = infos.get("final_info", {})
        now = infos["scene"]
        scenes = [final["scene"][i] if done[i] else now[i] for i in range(len(done))]
        reset_scenes = [now[i] if done[i] else None for i in range(len(done))]
        crashed = np.asarray(infos["crashed"], dtype=bool) if "crashed" in infos else None
        frames = reset_frames = None
        if "frame" in infos:  # copies: a clip keeps single frames, not the whole batch
            shown, ended, has_final = infos["frame"], final.get("frame"), final.get("_frame")
            frames = [
                (ended[i].copy() if has_final is not None and has_final[i] else None) if done[i] else shown[i].copy()
                for i in range(len(done))
            ]
            reset_frames = [shown[i].copy() if done[i] else None for i in range(len(done))]
        return cls(obs, rewards, terminated, truncated, scenes, reset_scenes, crashed, frames, reset_frames)
