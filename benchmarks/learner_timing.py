"""Where a training run's time goes, part by part, in the learner process and in the env workers.

Used by ``benchmarks/throughput.py --parts accounting``. Nothing here changes what a run computes:
the learner's methods are wrapped with timers for the duration of one ``train()`` call, and each env
worker runs :func:`timed_worker` (the real worker loop with its env methods and pipe ends timed),
which writes its totals to ``$LAFITE_WORKER_TIMES/<pid>.json`` when it is closed.

Timers nest: a part's time includes the parts listed under it (``PARTS`` gives the tree), and
:func:`exclusive` subtracts the children.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

LEARNER_PARTS: dict[str, str | None] = {
    # part: parent (None: a top-level part of an iteration)
    "rollout": None,
    "policy": "rollout",
    "env_adapter": "rollout",
    "vector_step": "env_adapter",
    "receive": "vector_step",
    "worker_wait": "receive",
    "unpack": "env_adapter",
    "feedback_loop": "env_adapter",
    "scene_text": "feedback_loop",
    "teacher": "feedback_loop",
    "feedback_log": "feedback_loop",
    "storage": "rollout",
    "logging": "rollout",
    "answers_awaited": "rollout",
    "returns": None,
    "update": None,
    "end_iteration": None,
}
"""The learner's parts: policy inference (``act`` and the statistics schedules read), the env
adapter (the vector step: sending actions, receiving the workers' replies (waiting for the bytes,
then unpickling them: ``receive``'s own time) and batching infos; the infos unpacked; the feedback
loop with scene text, teacher and ``feedback.jsonl``), rsl-rl storage, rsl-rl's per-step
logging; with ``feedback.asynchronous``, the wait for the answers still in flight when the rollout
ends (``answers_awaited``); then returns, the PPO update and the end of an iteration (metrics row, checkpoints)."""

WORKER_PARTS = ["step", "physics", "scene", "obs", "reset", "send", "first_reset", "idle"]
"""A worker's parts: an env's step, of which robosuite's step (fast physics, controller,
observables), the scene state and the flat observation (these three include the ones inside
resets); episode resets (autoresets); pickling and sending the replies; the seeded first reset;
waiting for the next command (idle, also while the learner updates)."""


class Clock:
    """Seconds and calls per part; with a ``tree``, a part counts only inside its parent (a pipe's
    ``recv`` is worker waiting inside a vector step, not at start-up)."""

    def __init__(self, tree: dict[str, str | None] | None = None) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        """This thread's CPU seconds (``time.thread_time``): on a machine with fewer cores than busy
        processes, wall time also counts the time the learner was preempted by a worker."""
        self.calls: dict[str, int] = defaultdict(int)
        self.tree = tree or {}
        self.active: dict[str, int] = defaultdict(int)

    def timed(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        parent = self.tree.get(part)

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            # outside its parent, or inside itself (``step`` calls ``send``, both a vector step): not again
            if (parent is not None and not self.active[parent]) or self.active[part]:
                return fn(*args, **kwargs)
            t0, c0 = time.perf_counter(), time.thread_time()
            self.active[part] += 1
            try:
                return fn(*args, **kwargs)
            finally:
                self.active[part] -= 1
                self.seconds[part] += time.perf_counter() - t0
                self.cpu[part] += time.thread_time() - c0
                self.calls[part] += 1

        return wrapper


@contextlib.contextmanager
def patched(targets: list[tuple[Any, str, str]], clock: Clock) -> Iterator[None]:
    """Wrap ``getattr(owner, name)`` with ``clock``'s timer for ``part``, for each target; undone after."""
    saved = []
    for owner, name, part in targets:
        original = next(k.__dict__[name] for k in owner.__mro__ if name in k.__dict__)
        saved.append((owner, name, owner.__dict__.get(name)))
        if isinstance(original, (classmethod, staticmethod)):
            setattr(owner, name, type(original)(clock.timed(part, original.__func__)))
        else:
            setattr(owner, name, clock.timed(part, original))
    try:
        yield
    finally:
        for owner, name, own in reversed(saved):
            if own is None:  # inherited: uncover the base class's again
                delattr(owner, name)
            else:
                setattr(owner, name, own)


def learner_targets() -> list[tuple[Any, str, str]]:
    """The learner methods timed, as ``(class, method, part)``."""
    from multiprocessing.connection import Connection

    from rsl_rl.utils.logger import Logger

    from lafite_core.envs.vector_env import PandaVectorEnv
    from lafite_core.envs.vector_infos import StepResult
    from lafite_core.feedback.jsonl import FeedbackLog
    from lafite_core.feedback.loop import FeedbackLoop
    from lafite_core.feedback.pending import PendingQueries
    from lafite_core.training.ppo import LafitePPO
    from lafite_core.training.rsl_env import LafiteRslEnv
    from lafite_core.training.runner import LafiteRunner

    return [
        (LafiteRunner, "rollout", "rollout"),
        (LafiteRunner, "update", "update"),
        (LafiteRunner, "end_iteration", "end_iteration"),
        (LafitePPO, "compute_returns", "returns"),
        (LafitePPO, "act", "policy"),
        (LafitePPO, "policy_stats", "policy"),
        (LafitePPO, "process_env_step", "storage"),
        (Logger, "process_env_step", "logging"),
        (LafiteRslEnv, "step", "env_adapter"),
        (LafiteRslEnv, "send", "env_adapter"),  # env.groups > 1: a step in parts
        (LafiteRslEnv, "receive", "env_adapter"),
        (LafiteRslEnv, "finish", "env_adapter"),
        (PandaVectorEnv, "step", "vector_step"),
        (PandaVectorEnv, "send", "vector_step"),
        (PandaVectorEnv, "receive", "vector_step"),
        (PandaVectorEnv, "gather", "vector_step"),
        (Connection, "recv", "receive"),
        (Connection, "_recv_bytes", "worker_wait"),
        (StepResult, "from_infos", "unpack"),
        (FeedbackLoop, "process", "feedback_loop"),
        (FeedbackLoop, "_query", "scene_text"),
        (FeedbackLoop, "_judge", "teacher"),
        (FeedbackLog, "write", "feedback_log"),
        (PendingQueries, "drain", "answers_awaited"),
    ]


def exclusive(seconds: dict[str, float], tree: dict[str, str | None]) -> dict[str, float]:
    """Each part's own time: its total less its children's (``self`` rows of a profile)."""
    own = {p: seconds.get(p, 0.0) for p in tree}
    for part, parent in tree.items():
        if parent is not None:
            own[parent] -= seconds.get(part, 0.0)
    return own


# -- the worker side ------------------------------------------------------------------------------
def timed_worker(conn: Any, env_kwargs: dict, indices: list[int]) -> None:
    """:func:`~lafite_core.envs.vector_worker.run_worker` with its parts timed; totals to a file at close."""
    from multiprocessing.connection import Connection

    from lafite_core.envs import vector_worker
    from lafite_core.envs.panda_env import PandaTaskEnv
    from lafite_core.envs.vector_worker import run_worker

    clock = Clock()
    targets = [
        (PandaTaskEnv, "step", "step"),
        (PandaTaskEnv, "_robosuite_step", "physics"),
        (PandaTaskEnv, "scene", "scene"),
        (PandaTaskEnv, "_flatten", "obs"),
        (Connection, "send", "send"),
        (Connection, "recv", "idle"),
    ]
    reset = PandaTaskEnv.reset
    first, later = clock.timed("first_reset", reset), clock.timed("reset", reset)

    def timed_reset(self: Any, *, seed: int | None = None, options: dict | None = None) -> Any:
        # a seeded reset is the vector env's first one (a hard reset); an autoreset is unseeded
        return (first if seed is not None else later)(self, seed=seed, options=options)

    t0 = time.perf_counter()
    out = Path(os.environ["LAFITE_WORKER_TIMES"]) / f"{os.getpid()}.json"

    written: list[bool] = []

    def write() -> None:
        data = {"wall_s": time.perf_counter() - t0, "envs": len(indices), "seconds": dict(clock.seconds)}
        out.write_text(json.dumps({**data, "cpu": dict(clock.cpu), "calls": dict(clock.calls)}))
        written.append(True)

    close = vector_worker.close_envs

    def close_and_write(envs: list[Any]) -> None:  # a closed worker ends with os._exit: write first
        close(envs)
        write()

    PandaTaskEnv.reset = timed_reset  # type: ignore[method-assign]
    vector_worker.close_envs = close_and_write  # type: ignore[assignment]
    with patched(targets, clock):
        run_worker(conn, env_kwargs, indices)
    if not written:  # it ended without a close (the main process went away)
        write()


@contextlib.contextmanager
def timed_run(worker_dir: Path) -> Iterator[Clock]:
    """Time the learner's parts, and have every env worker started inside time its own."""
    import lafite_core.envs.vector_env as vector_env

    clock = Clock(LEARNER_PARTS)
    worker_dir.mkdir(parents=True, exist_ok=True)
    old_env, old_worker = os.environ.get("LAFITE_WORKER_TIMES"), vector_env.run_worker
    os.environ["LAFITE_WORKER_TIMES"] = str(worker_dir)
    vector_env.run_worker = timed_worker  # type: ignore[assignment]
    try:
        with patched(learner_targets(), clock):
            yield clock
    finally:
        vector_env.run_worker = old_worker
        if old_env is None:
            os.environ.pop("LAFITE_WORKER_TIMES", None)
        else:
            os.environ["LAFITE_WORKER_TIMES"] = old_env


def worker_totals(worker_dir: Path) -> dict[str, Any]:
    """The workers' files summed: seconds per part, wall, and how many workers reported."""
    files = sorted(worker_dir.glob("*.json"))
    seconds: dict[str, float] = defaultdict(float)
    wall = 0.0
    for f in files:
        d = json.loads(f.read_text())
        wall += d["wall_s"]
        for k, v in d["seconds"].items():
            seconds[k] += v
    return {"workers": len(files), "wall_s": wall, "seconds": dict(seconds)}
