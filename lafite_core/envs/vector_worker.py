"""The worker process side of :class:`~lafite_core.envs.vector_env.PandaVectorEnv`: its loop and the
records it sends to the main process (named tuples: as cheap to pickle as plain ones, read by name)."""

from __future__ import annotations

import ctypes
import gc
import os
import signal
import sys
import traceback
import types
from typing import Any, NamedTuple

import numpy as np


class EnvStep(NamedTuple):
    """One env's step, as a worker sends it to the main process.

    An env whose episode ended was reset in the same step: ``obs`` is then the next episode's first
    observation, ``reset_info`` and ``reset_frame`` its first info and frame, ``final_obs`` the ended
    episode's last observation, and ``info`` and ``frame`` that episode's last ones.
    """

    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    reset_info: dict[str, Any] | None
    """``None`` unless the episode ended."""
    frame: np.ndarray | None
    """With rendering on (else ``None``); ``None`` for the envs of a crashed worker."""
    reset_frame: np.ndarray | None
    final_obs: np.ndarray | None


class ResetBatch(NamedTuple):
    """A worker's envs after ``reset``, as it sends them to the main process."""

    obs: np.ndarray
    """Stacked, one row per env."""
    infos: list[dict[str, Any]]
    frames: list[np.ndarray | None] | None
    """With rendering on, else ``None``."""


def run_worker(conn: Any, env_kwargs: dict, indices: list[int]) -> None:
    """A worker process's loop: make its envs, then answer ``reset``, ``step`` and ``close`` on ``conn``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C, `timeout`, `kill -- -PGID` and a cluster's scancel signal the whole process group:
    # the main process decides how to stop (it closes its workers; a worker whose main process
    # is gone reads EOF and exits), so a worker ignores both
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from lafite_core.envs.panda_env import PandaTaskEnv

    try:
        envs = [PandaTaskEnv(**env_kwargs) for _ in indices]
        conn.send(("ready", (envs[0].observation_space, envs[0].action_space)))
        render = envs[0].render_mode == "rgb_array"
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                obs, infos = [], []
                seeds, options = payload
                for env, seed, opts in zip(envs, seeds, options):
                    o, info = env.reset(seed=seed, options=opts)
                    obs.append(o)
                    infos.append(info)
                frames = [env.render() for env in envs] if render else None
                conn.send(("ok", ResetBatch(np.stack(obs), infos, frames)))
            elif cmd == "step":
                out: list[EnvStep] = []
                for env, action in zip(envs, payload):
                    o, r, term, trunc, info = env.step(action)
                    frame = env.render() if render else None  # the final frame of an ending episode
                    final_obs = reset_info = reset_frame = None
                    if term or trunc:
                        final_obs = o
                        o, reset_info = env.reset()
                        reset_frame = env.render() if render else None
                    out.append(EnvStep(o, r, term, trunc, info, reset_info, frame, reset_frame, final_obs))
                conn.send(("ok", out))
            elif cmd == "close":
                close_envs(envs)
                conn.send(("ok", None))
                # nothing is left to save: skip the interpreter's teardown of torch, numba and
                # robosuite (about 2 s per worker)
                sys.stdout.flush()
                sys.stderr.flush()
                ctypes.CDLL(None).fflush(None)  # C output too (MuJoCo's warnings), buffered in a file or pipe
                os._exit(0)
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        return
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass


def close_envs(envs: list[Any]) -> None:
    """Close ``envs`` with one garbage collection for all: robosuite's ``MjSim.free`` runs a full
    ``gc.collect()`` per env, and in a worker's heap (torch, numba, 16 envs) that took 5 s."""
    from robosuite.utils import binding_utils

    real = binding_utils.gc
    binding_utils.gc = types.SimpleNamespace(collect=lambda *args: 0)
    try:
        for env in envs:
            env.close()
    finally:
        binding_utils.gc = real
    gc.collect()


def stop_workers(conns: list[Any], procs: list[Any]) -> None:
    """Ask every worker to close its envs (all at once), then kill one still alive after 5 s (workers
    ignore SIGTERM, so ``Process.terminate`` would not stop them). Safe to call again on stopped workers."""
    asked = []
    for conn in conns:
        try:
            conn.send(("close", None))
            asked.append(conn)
        except (BrokenPipeError, EOFError, OSError):
            pass
    for conn in asked:
        try:
            if conn.poll(10):
                conn.recv()
        except (BrokenPipeError, EOFError, OSError):
            pass
    for proc in procs:
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=5)
