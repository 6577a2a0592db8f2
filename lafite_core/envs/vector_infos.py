"""Gymnasium's dict-of-arrays ``infos`` for :class:`~lafite_core.envs.vector_env.PandaVectorEnv`, and
:class:`StepResult`, the per-env view of one step that the feedback loop reads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lafite_core.values import SceneState


def batch_infos(items: Sequence[dict[str, Any] | None]) -> dict[str, Any]:
    """Per-env info dicts as Gymnasium's vector ``infos``: one array per key and a ``_key`` mask.

    Numbers and bools become arrays of their type, arrays are stacked, anything else is an
    object array, and a dict value is batched the same way (as ``gymnasium.vector.VectorEnv._add_info``
    does, in one pass per key).

    Example:
        >>> infos = batch_infos([{"a": 1}, None, {"a": 3, "b": "x"}])
        >>> infos["a"].tolist(), infos["_a"].tolist(), infos["b"].tolist()
        ([1, 0, 3], [True, False, True], [None, None, 'x'])
    """
    n = len(items)
    out: dict[str, Any] = {}
    for key in dict.fromkeys(k for d in items if d for k in d):
        idx = [i for i, d in enumerate(items) if d is not None and key in d]
        first = items[idx[0]][key]  # type: ignore[index]
        array: Any
        if isinstance(first, dict):
            array = batch_infos([d.get(key) if d is not None else None for d in items])
        elif type(first) in (int, float, bool) or isinstance(first, np.number):
            array = np.zeros(n, dtype=type(first))
            array[idx] = [items[i][key] for i in idx]  # type: ignore[index]
        elif isinstance(first, np.ndarray):
            array = np.zeros((n, *first.shape), dtype=first.dtype)
            for i in idx:
                array[i] = items[i][key]  # type: ignore[index]
        else:
            array = np.full(n, None, dtype=object)
            for i in idx:
                array[i] = items[i][key]  # type: ignore[index]
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        out[key], out[f"_{key}"] = array, mask
    return out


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
