"""Vectorised Lafite envs in worker processes: a :class:`gymnasium.vector.VectorEnv` with same-step autoreset.

Each worker process owns ``num_envs / workers`` environments and steps them in turn; the
main process sends one batch of actions per step. :class:`PandaVectorEnv` speaks Gymnasium's
vector API (``metadata["autoreset_mode"]`` is :attr:`AutoresetMode.SAME_STEP
<gymnasium.vector.AutoresetMode>`), so Gymnasium's vector wrappers apply to it:

- ``reset(seed=s, options=None) -> (obs, infos)``: env ``i`` is seeded ``s + i``; ``options``
  go to every env's ``reset`` (``{"episode_steps": n}`` cuts the first episodes short).
- ``step(actions) -> (obs, rewards, terminated, truncated, infos)``: an env whose episode
  ended is reset in the same step; ``obs[i]`` is then the first observation of its next
  episode and the ended episode's last observation and info are in ``infos["final_obs"]`` and
  ``infos["final_info"]``.

``infos`` follows Gymnasium's dict-of-arrays convention: each key holds an array over the envs
and ``"_key"`` a boolean mask of the envs that have it.

====================  ========================================================================
key                   per env
====================  ========================================================================
``scene``             the :class:`SceneState` that matches ``obs[i]`` (an ended env: the first
                      scene of its next episode); object array, at ``reset`` and every ``step``
``success``           whether the task is solved in that scene (bool)
``crashed``           (``step`` only, every env) whether its worker died this step and was
                      replaced: the episode is reported truncated with reward 0 (bool)
``frame``             with rendering on (``render_mode="rgb_array"``): the camera frame that
                      matches ``obs[i]``, ``(num_envs, H, W, 3)`` uint8
``final_obs``         masked by ``_final_obs`` = the envs whose episode ended this step: its
                      last observation (object array; a crashed env: the last one seen)
``final_info``        the ended episodes' last infos, itself a dict of arrays with masks:
                      ``scene`` (a crashed env: the last scene seen), ``success`` and, with
                      rendering on, ``frame`` (not for a crashed env)
====================  ========================================================================

:meth:`StepResult.from_infos` turns one step's return into per-env lists (the scene after the
step, an ended episode's final one; the next episode's first scene), as the feedback loop reads
them.

A worker that dies (segfault, ``kill -9``, an exception inside MuJoCo or robosuite) is
replaced: a new process re-creates its envs, their episodes are reported as truncated
(``infos["crashed"]`` marks them) and stepping goes on. More than ``max_restarts`` crashes in
one run raise :class:`WorkerCrashed`.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.util as mp_util
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from lafite_core.envs.tasks import BUILTIN_TASKS, TaskSpec, builtin_task
from lafite_core.envs.vector_infos import StepResult
from lafite_core.envs.vector_worker import EnvStep, ResetBatch, run_worker, stop_workers

__all__ = ["AUTO_WORKERS_ENV", "PandaVectorEnv", "StepResult", "WorkerCrashed", "resolve_workers"]

log = logging.getLogger("lafite.vector_env")


class WorkerCrashed(RuntimeError):
    """Env workers crashed more often than allowed (``env.max_worker_restarts``)."""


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


class PandaVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` Lafite task envs split over ``workers`` processes, a Gymnasium vector env.

    Same-step autoreset; ``infos`` keys are listed in the module docstring.

    Example:
        >>> venv = PandaVectorEnv({"task": "lift"}, num_envs=4, workers=2)           # doctest: +SKIP
        >>> obs, infos = venv.reset(seed=0)                                         # doctest: +SKIP
        >>> obs, rewards, terminated, truncated, infos = venv.step(np.zeros((4, 4)))  # doctest: +SKIP
        >>> infos["scene"][0].distance("gripper", "cube")                           # doctest: +SKIP
        >>> venv.close()                                                            # doctest: +SKIP
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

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
        task = env_kwargs.get("task", "lift")
        self.task: TaskSpec | None = task if isinstance(task, TaskSpec) else BUILTIN_TASKS.get(task)
        """The task (a teacher wrapped around this env reads it; ``None``: a plugin's, given by name)."""
        horizon = env_kwargs.get("horizon")
        if horizon is None:  # the task's, as PandaTaskEnv takes it
            horizon = (builtin_task(task) if isinstance(task, str) else task).horizon
        self.horizon = int(horizon)
        """Steps of an episode: ``env_kwargs["horizon"]``, else the task's (``TaskSpec.horizon``)."""
        # one BLAS/OpenMP thread per worker: small matrices, and the cores are shared
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        self._ctx = mp.get_context("spawn")
        splits = np.array_split(np.arange(num_envs), workers)
        self._slices = [list(map(int, s)) for s in splits]
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        # workers ignore SIGTERM, so multiprocessing's exit (terminate, then join its children) would
        # wait forever on a vector env never closed: a finalizer of priority >= 0 runs before that,
        # in any process, and stops them (filled in place: it sees every worker, restarted ones too)
        self._stop = mp_util.Finalize(self, stop_workers, args=(self._conns, self._procs), exitpriority=10)
        for idx in self._slices:
            conn, proc = self._spawn(idx)
            self._conns.append(conn)
            self._procs.append(proc)
        spaces = [self._recv(c) for c in self._conns]
        self.single_observation_space, self.single_action_space = spaces[0]
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.obs_dim = int(np.prod(self.single_observation_space.shape or (0,)))
        self._seed = 0
        # per env, the last observation and info seen: a crashed env's final ones
        self._last_obs: list[np.ndarray | None] = [None] * num_envs
        self._last_infos: list[dict[str, Any] | None] = [None] * num_envs
        self.renders = env_kwargs.get("render_mode") == "rgb_array"
        self.render_mode = "rgb_array" if self.renders else None
        self.frames: list[np.ndarray | None] | None = None
        """With rendering on, each env's frame after the last :meth:`reset` (else ``None``)."""
        self._shown: list[np.ndarray | None] = [None] * num_envs
        self._replies: dict[int, tuple[list[EnvStep], bool]] = {}  # worker: (its rows of this step, restarted)
        self._failed: dict[int, str] = {}
        self._in_flight: set[int] = set()  # workers sent a step whose reply is not received yet

    def _spawn(self, idx: list[int]) -> tuple[Any, Any]:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=run_worker, args=(child, self._env_kwargs, idx), daemon=True)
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

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env; env ``i`` is seeded with ``seed + i`` (unseeded with ``seed=None``).

        ``options`` are passed to every env's ``reset``. With ``stagger``, env ``i``'s first
        episode is ``i * horizon / num_envs`` steps short (unless ``options`` sets ``episode_steps``).
        """
        super().reset(seed=seed)
        self.drain()
        if seed is not None:
            self._seed = seed
        horizon = self.horizon
        for conn, idx in zip(self._conns, self._slices):
            opts: list[dict[str, Any] | None] = []
            for i in idx:
                o = dict(options) if options else {}
                if self.stagger:
                    o.setdefault("episode_steps", horizon - (i * horizon) // self.num_envs)
                opts.append(o or None)
            conn.send(("reset", ([None if seed is None else seed + i for i in idx], opts)))
        obs, infos, frames = [], [], []  # type: list[np.ndarray], list[dict[str, Any]], list[np.ndarray | None]
        for conn in self._conns:
            reply: ResetBatch = self._recv(conn)
            obs.append(reply.obs)
            infos.extend(reply.infos)
            frames.extend(reply.frames or [None] * len(reply.infos))
        batch = np.concatenate(obs)
        self._last_obs, self._last_infos = list(batch.copy()), list(infos)  # a caller may change obs in place
        self.frames = frames if self.renders else None
        self._shown = list(frames)
        return batch, self._batch_infos([self._with_frame(info, f) for info, f in zip(infos, frames)])

    def _batch_infos(self, items: Sequence[dict[str, Any] | None]) -> dict[str, Any]:
        """Per-env infos (``None``: none from that env) as one dict of arrays with ``_key`` masks, by
        Gymnasium's own :meth:`VectorEnv._add_info <gymnasium.vector.VectorEnv._add_info>`."""
        infos: dict[str, Any] = {}
        for i, info in enumerate(items):
            if info is not None:
                infos = self._add_info(infos, info, i)
        return infos

    def _with_frame(self, info: dict[str, Any], frame: np.ndarray | None, **extra: Any) -> dict[str, Any]:
        out = {**info, **extra}
        if frame is not None:
            out["frame"] = frame
        return out

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env once (see the module docstring for ``infos``); ended envs are reset at once."""
        self.send(actions)
        return self.gather()

    # -- a step in parts: the learner works on one group of workers while another steps -----------
    def worker_groups(self, groups: int) -> list[list[int]]:
        """The workers split into ``groups`` runs of consecutive workers (``env.groups``).

        Example:
            >>> venv.worker_groups(2)  # doctest: +SKIP
            [[0], [1]]
        """
        if groups < 1 or groups > self.workers:
            raise ValueError(
                f"env.groups must be between 1 and env.workers ({self.workers}); received {groups}: "
                "each group is stepped by its own workers (raise env.workers or lower env.groups)"
            )
        return [list(map(int, g)) for g in np.array_split(np.arange(self.workers), groups)]

    def group_envs(self, workers: Sequence[int]) -> list[int]:
        """The envs that ``workers`` step, in order."""
        return [i for w in workers for i in self._slices[w]]

    def send(self, actions: np.ndarray, workers: Sequence[int] | None = None) -> None:
        """Send ``actions`` (every env's row) to ``workers`` (default: all), which start stepping;
        :meth:`receive` and :meth:`gather` collect the step."""
        actions = np.asarray(actions, dtype=np.float32)
        for w in range(self.workers) if workers is None else workers:
            if w in self._in_flight:
                raise RuntimeError(f"env worker {w} was sent a step before its last one was received")
            self._in_flight.add(w)
            try:
                self._conns[w].send(("step", actions[self._slices[w]]))
            except (BrokenPipeError, OSError) as exc:
                self._failed[w] = f"{type(exc).__name__} sending to the worker"

    def receive(self, workers: Sequence[int]) -> np.ndarray:
        """Wait for ``workers``' replies to their last :meth:`send` (a crashed worker is replaced: its
        envs start new episodes); their envs' observations (:meth:`group_envs` order). A reply is kept
        until :meth:`gather`: a worker may be sent its next step first (one in flight, one kept)."""
        self._await(workers)
        return np.stack([r.obs for w in workers for r in self._replies[w][0]])

    def _await(self, workers: Sequence[int]) -> None:
        # leaving _in_flight = a reply read (or a dead worker given up); a kept reply's worker may owe the next
        for w in workers:
            if w in self._replies:
                continue
            conn = self._conns[w]
            if w not in self._failed:
                try:
                    status, payload = conn.recv()
                except (EOFError, OSError):
                    self._failed[w] = f"worker process exited (exit code {self._procs[w].exitcode})"
                else:
                    self._in_flight.discard(w)
                    if status == "ok":
                        self._replies[w] = (payload, False)
                        continue
                    self._failed[w] = str(payload).strip().splitlines()[-1]
            self._in_flight.discard(w)  # nothing more comes from a dead worker (and _restart may raise)
            self._replies[w] = (self._restart(w, self._failed.pop(w)), True)

    def drain(self) -> None:
        """Drop every reply kept or still coming (a step left in flight when a rollout stopped early)."""
        self._replies.clear()
        self._await(sorted(self._in_flight))
        self._replies.clear()

    def gather(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """The step that every worker was sent (the oldest not yet gathered), as :meth:`step` returns it."""
        self._await(range(self.workers))
        rows: list[EnvStep] = []
        crashed = np.zeros(self.num_envs, dtype=bool)
        for w, idx in enumerate(self._slices):
            replies, restarted = self._replies.pop(w)
            rows.extend(replies)
            crashed[idx] = restarted
        obs = np.stack([r.obs for r in rows])
        rewards = np.array([r.reward for r in rows], dtype=np.float32)
        terminated = np.array([r.terminated for r in rows], dtype=bool)
        truncated = np.array([r.truncated for r in rows], dtype=bool)
        now: list[dict[str, Any]] = []
        final: list[dict[str, Any] | None] = []
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i, r in enumerate(rows):
            ended = r.reset_info is not None
            current = r.info if r.reset_info is None else r.reset_info
            shown = r.reset_frame if ended else r.frame
            now.append(self._with_frame(current, shown, crashed=bool(crashed[i])))
            final.append(self._with_frame(r.info, r.frame) if ended else None)
            if ended:
                final_obs[i] = r.final_obs
            self._last_obs[i], self._last_infos[i], self._shown[i] = r.obs, current, shown
        infos = self._batch_infos(now)
        done = terminated | truncated
        if done.any():
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"], infos["_final_info"] = self._batch_infos(final), done.copy()
        return obs, rewards, terminated, truncated, infos

    def _restart(self, w: int, reason: str) -> list[EnvStep]:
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
        reply: ResetBatch = self._recv(conn)
        rows = []
        for k, i in enumerate(idx):
            last_info = self._last_infos[i] or reply.infos[k]
            last_obs = self._last_obs[i] if self._last_obs[i] is not None else reply.obs[k]
            frame = reply.frames[k] if reply.frames else None
            rows.append(
                EnvStep(
                    obs=reply.obs[k],
                    reward=0.0,
                    terminated=False,
                    truncated=True,
                    info=last_info,
                    reset_info=reply.infos[k],
                    frame=None,
                    reset_frame=frame,
                    final_obs=last_obs,
                )
            )
        return rows

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each env's current camera frame (the one that matches the last observation), with rendering on."""
        shown = [f for f in self._shown if f is not None]
        return tuple(shown) if self.renders and len(shown) == self.num_envs else None

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the worker processes (each closes its envs)."""
        if hasattr(self, "_stop"):
            self._stop()  # once: a finalizer runs its callback at most once
