"""Vectorised Lafite envs in worker processes, auto-reset in the same step.

Each worker process owns ``num_envs / workers`` environments and steps them in turn; the
main process sends one batch of actions per step and gets back observations, rewards,
terminations, truncations and the :class:`SceneState` of every env. When an episode ends the
worker resets that env at once and returns the first observation of the next episode along
with the final scene of the one that ended (``final_scenes``).

A worker that dies (segfault, ``kill -9``, an exception inside MuJoCo or robosuite) is
replaced: a new process re-creates its envs, their episodes are reported as truncated
(``crashed`` marks them) and stepping goes on. More than ``max_restarts`` crashes in one run
raise :class:`WorkerCrashed`.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from lafite_core.values import SceneState

log = logging.getLogger("lafite.vector_env")


class WorkerCrashed(RuntimeError):
    """Env workers crashed more often than allowed (``env.max_worker_restarts``)."""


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
    crashed: np.ndarray | None = None
    """Per env, whether its worker crashed at this step (the episode is then reported truncated,
    with reward 0 and its last known scene as the final scene)."""
    frames: list[np.ndarray | None] | None = None
    """With rendering on (``env_kwargs`` ``render_mode="rgb_array"``): each env's camera frame
    after the step (an ending episode's final frame; ``None`` for a crashed env). Else ``None``."""
    reset_frames: list[np.ndarray | None] | None = None
    """With rendering on: for an env that just ended, the first frame of its next episode."""


def _worker(conn: Any, env_kwargs: dict, indices: list[int]) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C reaches the whole process group: the main process decides how to stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from lafite_core.panda_env import PandaTaskEnv

    try:
        envs = [PandaTaskEnv(**env_kwargs) for _ in indices]
        conn.send(("ready", int(np.prod(envs[0].observation_space.shape or (0,)))))
        render = envs[0].render_mode == "rgb_array"
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                obs, scenes = [], []
                seeds, lengths = payload
                for env, seed, length in zip(envs, seeds, lengths):
                    o, info = env.reset(seed=seed, options=None if length is None else {"episode_steps": length})
                    obs.append(o)
                    scenes.append(info["scene"])
                frames = [env.render() for env in envs] if render else None
                conn.send(("ok", (np.stack(obs), scenes, frames)))
            elif cmd == "step":
                out = []
                for env, action in zip(envs, payload):
                    o, r, term, trunc, info = env.step(action)
                    frame = env.render() if render else None  # the final frame of an ending episode
                    reset_scene = reset_frame = None
                    if term or trunc:
                        o, reset_info = env.reset()
                        reset_scene = reset_info["scene"]
                        reset_frame = env.render() if render else None
                    out.append((o, r, term, trunc, info["scene"], reset_scene, frame, reset_frame))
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


AUTO_WORKERS_ENV = "LAFITE_AUTO_WORKERS"
"""Caps ``env.workers: auto`` (set by ``lafite compare --executor ray`` to a run's CPUs minus the learner)."""


def resolve_workers(workers: int | str, num_envs: int) -> int:
    """``env.workers`` as a number: ``"auto"`` is one per core this process may use, at most ``num_envs``.

    Example:
        >>> resolve_workers(4, num_envs=2)
        2
    """
    if workers == "auto":
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
        # a run that an executor gave a share of a machine (a Ray task's CPUs) uses that share
        granted = os.environ.get(AUTO_WORKERS_ENV, "")
        if granted.isdigit() and int(granted) >= 1:
            cores = min(cores, int(granted))
        return max(1, min(cores, num_envs))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"env.workers must be 'auto' or an integer >= 1; received {workers!r}")
    return min(workers, num_envs)


class PandaVectorEnv:
    """``num_envs`` Lafite task envs split over ``workers`` processes.

    Example:
        >>> venv = PandaVectorEnv({"task": "lift"}, num_envs=4, workers=2)  # doctest: +SKIP
        >>> obs, scenes = venv.reset(seed=0)                               # doctest: +SKIP
        >>> res = venv.step(np.zeros((4, 4), np.float32))                  # doctest: +SKIP
        >>> venv.close()                                                   # doctest: +SKIP
    """

    def __init__(
        self,
        env_kwargs: dict,
        num_envs: int,
        workers: int | str = "auto",
        max_restarts: int = 10,
        stagger: bool = False,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"env.num_envs must be >= 1; received {num_envs}")
        workers = resolve_workers(workers, num_envs)
        self.workers = workers
        self.stagger = bool(stagger)
        self.num_envs = num_envs
        self.num_actions = 4
        self.max_restarts = max_restarts
        self.restarts = 0
        self._env_kwargs = env_kwargs
        # one BLAS/OpenMP thread per worker: small matrices, and the cores are shared
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        self._ctx = mp.get_context("spawn")
        splits = np.array_split(np.arange(num_envs), workers)
        self._slices = [list(map(int, s)) for s in splits]
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        for idx in self._slices:
            conn, proc = self._spawn(idx)
            self._conns.append(conn)
            self._procs.append(proc)
        dims = [self._recv(c) for c in self._conns]
        self.obs_dim = int(dims[0])
        self._seed = 0
        self._last_scenes: list[SceneState | None] = [None] * num_envs
        self.renders = env_kwargs.get("render_mode") == "rgb_array"
        self.frames: list[np.ndarray | None] | None = None
        """With rendering on, each env's frame after the last :meth:`reset` (else ``None``)."""
        self._closed = False

    def _spawn(self, idx: list[int]) -> tuple[Any, Any]:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_worker, args=(child, self._env_kwargs, idx), daemon=True)
        proc.start()
        child.close()
        return parent, proc

    @property
    def worker_pids(self) -> list[int]:
        return [int(p.pid) for p in self._procs]

    def _recv(self, conn: Any) -> Any:
        try:
            status, payload = conn.recv()
        except EOFError:
            raise RuntimeError("an env worker process died; see its output above") from None
        if status == "error":
            raise RuntimeError(f"an env worker failed:\n{payload}")
        return payload

    def reset(self, seed: int) -> tuple[np.ndarray, list[SceneState]]:
        """Reset every env; env ``i`` is seeded with ``seed + i``.

        With ``stagger``, env ``i``'s first episode is ``i * horizon / num_envs`` steps short.
        """
        self._seed = seed
        horizon = int(self._env_kwargs.get("horizon", 100))
        for conn, idx in zip(self._conns, self._slices):
            lengths = [horizon - (i * horizon) // self.num_envs if self.stagger else None for i in idx]
            conn.send(("reset", ([seed + i for i in idx], lengths)))
        obs, scenes, frames = [], [], []  # type: list[np.ndarray], list[SceneState], list[np.ndarray | None]
        for conn in self._conns:
            o, s, f = self._recv(conn)
            obs.append(o)
            scenes.extend(s)
            frames.extend(f or [None] * len(s))
        self._last_scenes = list(scenes)
        self.frames = frames if self.renders else None
        return np.concatenate(obs), scenes

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, dtype=np.float32)
        failed: dict[int, str] = {}
        for w, (conn, idx) in enumerate(zip(self._conns, self._slices)):
            try:
                conn.send(("step", actions[idx]))
            except (BrokenPipeError, OSError) as exc:
                failed[w] = f"{type(exc).__name__} sending to the worker"
        rows: list[tuple] = []
        crashed = np.zeros(self.num_envs, dtype=bool)
        for w, (conn, idx) in enumerate(zip(self._conns, self._slices)):
            if w not in failed:
                try:
                    status, payload = conn.recv()
                except (EOFError, OSError):
                    failed[w] = f"worker process exited (exit code {self._procs[w].exitcode})"
                else:
                    if status == "ok":
                        rows.extend(payload)
                        continue
                    failed[w] = str(payload).strip().splitlines()[-1]
            rows.extend(self._restart(w, failed[w]))
            crashed[idx] = True
        res = StepResult(
            obs=np.stack([r[0] for r in rows]),
            rewards=np.array([r[1] for r in rows], dtype=np.float32),
            terminated=np.array([r[2] for r in rows], dtype=bool),
            truncated=np.array([r[3] for r in rows], dtype=bool),
            scenes=[r[4] for r in rows],
            reset_scenes=[r[5] for r in rows],
            crashed=crashed,
            frames=[r[6] for r in rows] if self.renders else None,
            reset_frames=[r[7] for r in rows] if self.renders else None,
        )
        for i, (scene, reset_scene) in enumerate(zip(res.scenes, res.reset_scenes)):
            self._last_scenes[i] = reset_scene if reset_scene is not None else scene
        return res

    def _restart(self, w: int, reason: str) -> list[tuple]:
        """Replace worker ``w``; its envs start new episodes, reported as truncated this step."""
        self.restarts += 1
        idx = self._slices[w]
        if self.restarts > self.max_restarts:
            raise WorkerCrashed(
                f"env workers crashed {self.restarts} times, more than env.max_worker_restarts="
                f"{self.max_restarts}; last: envs {idx}: {reason}"
            )
        log.warning("env worker for envs %s crashed (%s); restarting it (%d so far)", idx, reason, self.restarts)
        old = self._procs[w]
        if old.is_alive():
            old.kill()
        old.join(timeout=5)
        self._conns[w].close()
        conn, proc = self._spawn(idx)
        self._conns[w], self._procs[w] = conn, proc
        self._recv(conn)
        conn.send(("reset", ([self._seed + 7919 * self.restarts + i for i in idx], [None] * len(idx))))
        obs, scenes, frames = self._recv(conn)
        rows = []
        for k, i in enumerate(idx):
            last = self._last_scenes[i] or scenes[k]
            rows.append((obs[k], 0.0, False, True, last, scenes[k], None, frames[k] if frames else None))
        return rows

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
                if conn.poll(10):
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
