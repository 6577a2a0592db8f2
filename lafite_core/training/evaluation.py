"""Deterministic evaluation: N fresh, seeded episodes with the teacher off."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from lafite_core.envs.vector_env import PandaVectorEnv


def evaluate(
    policy: Callable[[TensorDict], torch.Tensor],
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    num_envs: int = 16,
    workers: int | str = "auto",
) -> dict[str, Any]:
    """Run ``episodes`` episodes (episode j seeded with ``seed + j``) with deterministic actions.

    Returns success rate, mean env return and mean episode length, and the per-episode rows.
    """
    if episodes <= 0:
        return {
            "episodes": 0,
            "success_rate": None,
            "mean_env_return": None,
            "mean_episode_length": None,
            "per_episode": [],
        }
    n = max(1, min(num_envs, episodes))
    venv = PandaVectorEnv(env_kwargs, num_envs=n, workers=workers)
    rows: list[dict[str, Any]] = []
    try:
        while len(rows) < episodes:
            base = seed + (len(rows) // n) * n
            rows += _batch(policy, venv, base)[: episodes - len(rows)]
    finally:
        venv.close()
    return {
        "episodes": len(rows),
        "seed": seed,
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "mean_env_return": float(np.mean([r["return"] for r in rows])),
        "mean_episode_length": float(np.mean([r["length"] for r in rows])),
        "per_episode": rows,
    }


def _batch(policy: Callable[[TensorDict], torch.Tensor], venv: PandaVectorEnv, base: int) -> list[dict[str, Any]]:
    """One episode in each env (env i seeded with ``base + i``), each until it ends."""
    n = venv.num_envs
    obs, _ = venv.reset(seed=base)
    active = np.ones(n, dtype=bool)
    ret, length, success = np.zeros(n), np.zeros(n, dtype=int), np.zeros(n, dtype=bool)
    while active.any():
        with torch.inference_mode():
            td = TensorDict({"policy": torch.as_tensor(obs)}, batch_size=[n])
            act = policy(td).clamp(-1, 1).cpu().numpy()
        obs, rewards, terminated, truncated, _ = venv.step(act)
        ret[active] += rewards[active]
        length[active] += 1
        success[active] |= terminated[active]
        active &= ~(terminated | truncated)
    return [
        {"seed": base + i, "success": bool(success[i]), "return": float(ret[i]), "length": int(length[i])}
        for i in range(n)
    ]
