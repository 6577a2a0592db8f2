"""Vectorised Lafite envs in worker processes, auto-reset in the same step.

Each worker process owns ``num_envs / workers`` environments and steps them in turn; the
main process sends one batch of actions per step and gets back observations, rewards,
terminations, truncations and the :class:`SceneState` of every env. When an episode ends the
worker resets that env at once and returns the first observation of the next episode along
with the final scene of the one that ended (``final_scenes``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from lafite_core.values import SceneState


@dataclass
class StepResult:
    """What one vector step returns (arrays have leading dimension ``num_envs``)."""

    obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    scenes: list[SceneState]
    """Scene after the step; for an env that just ended, the final scene of that episode."""
    reset_scenes: list[SceneState | None]
    """For an env that just ended, the first scene of its next episode; otherwise ``None``."""


def _worker(conn: Any, env_kwargs: dict, indices: list[int]) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from lafite_core.panda_env import PandaTaskEnv

    try:
        envs = [PandaTaskEnv(**env_kwargs) for _ in indices]
        conn.send(("ready", int(np.prod(envs[0].observation_space.shape or (0,)))))
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                obs, scenes = [], []
                for env, seed in zip(envs, payload):
                    o, info = env.reset(seed=seed)
                    obs.append(o)
                    scenes.append(info["scene"])
                conn.send(("ok", (np.stack(obs), scenes)))
            elif cmd == "step":
                out = []
                for env, action in zip(envs, payload):
                    o, r, term, trunc, info = env.step(action)
                    reset_scene = None
                    if term or trunc:
                        o, reset_info = env.reset()
                        reset_scene = reset_info["scene"]
                    out.append((o, r, term, trunc, info["scene"], reset_scene))
                conn.send(("ok", out))
            elif cmd == "close":
                for env in envs:
                    env.close()
                conn.send(("ok", None))
                return
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        return
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass


class PandaVectorEnv:
    """``num_envs`` Lafite task envs split over ``workers`` processes.

    Example:
        >>> venv = PandaVectorEnv({"task": "lift"}, num_envs=4, workers=2)  # doctest: +SKIP
        >>> obs, scenes = venv.reset(seed=0)                               # doctest: +SKIP
        >>> res = venv.step(np.zeros((4, 4), np.float32))                  # doctest: +SKIP
        >>> venv.close()                                                   # doctest: +SKIP
    """

    def __init__(self, env_kwargs: dict, num_envs: int, workers: int = 2) -> None:
        if num_envs < 1:
            raise ValueError(f"env.num_envs must be >= 1; received {num_envs}")
        if workers < 1:
            raise ValueError(f"env.workers must be >= 1; received {workers}")
        workers = min(workers, num_envs)
        self.num_envs = num_envs
        self.num_actions = 4
        # one BLAS/OpenMP thread per worker: small matrices, and the cores are shared
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        ctx = mp.get_context("spawn")
        splits = np.array_split(np.arange(num_envs), workers)
        self._slices = [list(map(int, s)) for s in splits]
        self._conns = []
        self._procs = []
        for idx in self._slices:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, env_kwargs, idx), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        dims = [self._recv(c) for c in self._conns]
        self.obs_dim = int(dims[0])
        self._closed = False

    def _recv(self, conn: Any) -> Any:
        try:
            status, payload = conn.recv()
        except EOFError:
            raise RuntimeError("an env worker process died; see its output above") from None
        if status == "error":
            raise RuntimeError(f"an env worker failed:\n{payload}")
        return payload

    def reset(self, seed: int) -> tuple[np.ndarray, list[SceneState]]:
        """Reset every env; env ``i`` is seeded with ``seed + i``."""
        for conn, idx in zip(self._conns, self._slices):
            conn.send(("reset", [seed + i for i in idx]))
        obs, scenes = [], []
        for conn in self._conns:
            o, s = self._recv(conn)
            obs.append(o)
            scenes.extend(s)
        return np.concatenate(obs), scenes

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, dtype=np.float32)
        for conn, idx in zip(self._conns, self._slices):
            conn.send(("step", actions[idx]))
        rows = []
        for conn in self._conns:
            rows.extend(self._recv(conn))
        return StepResult(
            obs=np.stack([r[0] for r in rows]),
            rewards=np.array([r[1] for r in rows], dtype=np.float32),
            terminated=np.array([r[2] for r in rows], dtype=bool),
            truncated=np.array([r[3] for r in rows], dtype=bool),
            scenes=[r[4] for r in rows],
            reset_scenes=[r[5] for r in rows],
        )

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
                conn.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
