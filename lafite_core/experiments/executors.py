"""Where a sweep's (arm, seed) runs execute: :data:`EXECUTORS` by name (``lafite compare --executor``),
each an :data:`Executor`. ``local`` is the embedded one (:func:`lafite_core.experiments.jobs.run_local`);
``ray`` runs them as Ray tasks on a cluster (:func:`run_ray`).

Each run is one Ray task asking for ``cpus_per_run`` CPUs (its env workers plus the learner;
``env.workers: auto`` then means that many minus one), so Ray packs runs onto nodes. Results land
in the sweep directory exactly as with the local executor. Two storage cases (``storage``):

* ``shared``: the sweep directory is on storage every node sees (NFS, a cluster filesystem). The
  run writes there directly, ``resume.pt`` included, so a run whose node dies is retried by Ray
  (``max_retries``) and resumes from its last full iteration (``lafite train --resume``: no
  iteration twice).
* ``driver``: only the driver sees it. The run writes into a temporary directory on its node and
  its files come back to the driver when it ends (checkpoints only with ``checkpoints=True``); a
  retried run starts again.
* ``auto`` (default): a probe file the driver writes into the sweep directory tells each task
  which case it is in.

Every finished run gets ``ray.json`` (node, attempts, storage); the summary lists retried runs.
Ctrl-C cancels the Ray tasks; finished runs stay reusable, as with the local executor.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lafite_core.atomic import write_atomic
from lafite_core.config import ConfigError
from lafite_core.envs.vector_env import AUTO_WORKERS_ENV
from lafite_core.experiments.jobs import CompareInterrupted, Job, move_aside, run_local, train_job

INSTALL = 'pip install "lafite[ray]"'
STORAGE = ("auto", "shared", "driver")
PROBE = ".lafite-storage-probe"


class SweepFailed(RuntimeError):
    """Runs of a Ray sweep failed for good (retries spent); the finished ones are kept."""


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray: {INSTALL}") from None
    return ray


def _monitor_class(ray: Any) -> Any:
    @ray.remote(num_cpus=0)
    class Monitor:
        """Lives on the driver's node: which node each run is on, its attempts and env steps."""

        def __init__(self) -> None:
            self.runs: dict[str, dict[str, Any]] = {}

        def started(self, key: str, node: str) -> int:
            run = self.runs.setdefault(key, {"attempts": 0, "steps": 0, "nodes": []})
            run["attempts"] += 1
            run["nodes"].append(node)
            run["t0"] = time.time()
            return int(run["attempts"])

        def progress(self, key: str, steps: int, total: int) -> None:
            run = self.runs.setdefault(key, {"attempts": 1, "nodes": []})
            run.update(steps=steps, total=total, t=time.time())

        def snapshot(self) -> dict[str, dict[str, Any]]:
            return self.runs

    return Monitor


def env_steps(metrics: Path) -> int | None:
    """The ``env_steps`` column (found by its header) of the last row of a run's ``metrics.csv``;
    ``None`` while there is no such row (no file yet, only the header, or a row half written)."""
    try:
        text = metrics.read_text(encoding="utf-8")
    except OSError:
        return None
    rows = list(csv.DictReader(io.StringIO(text)))
    steps = rows[-1].get("env_steps") if rows else None
    return int(steps) if steps and steps.isdigit() else None


def _report(run_dir: Path, key: str, total: int, monitor: Any, stop: threading.Event) -> None:
    while not stop.wait(2.0):
        steps = env_steps(run_dir / "metrics.csv")
        if steps is not None:
            monitor.progress.remote(key, steps, total)


def _task(
    key: str, config_text: str, run_dir: str, probe: str, storage: str, checkpoints: bool, cpus: int, monitor: Any
) -> dict[str, Any]:
    """One (arm, seed) run inside a Ray worker process."""
    import ray
    import yaml

    node = ray.get_runtime_context().get_node_id()
    attempt = ray.get(monitor.started.remote(key, node))
    if storage == "auto":
        marker = Path(run_dir).parent.parent / PROBE
        shared = marker.is_file() and marker.read_text().strip() == probe
    else:
        shared = storage == "shared"
    os.environ[AUTO_WORKERS_ENV] = str(max(1, cpus - 1))
    where = Path(run_dir) if shared else Path(tempfile.mkdtemp(prefix="lafite-ray-"))
    where.mkdir(parents=True, exist_ok=True)
    with open(where / "ray_attempts.jsonl", "a", encoding="utf-8") as fh:  # one line per attempt
        fh.write(json.dumps({"attempt": attempt, "node": node, "time": time.time()}) + "\n")
    cfg = yaml.safe_load(config_text)
    total = int(cfg["train"]["total_steps"])
    stop = threading.Event()
    reporter = threading.Thread(target=_report, args=(where, key, total, monitor, stop), daemon=True)
    reporter.start()
    try:
        train_job(config_text, str(where), False)
    finally:
        stop.set()
        reporter.join(timeout=5)
    files: dict[str, bytes] = {}
    if not shared:
        for p in where.rglob("*"):
            if p.is_file() and (checkpoints or p.suffix != ".pt"):
                files[str(p.relative_to(where))] = p.read_bytes()
        shutil.rmtree(where, ignore_errors=True)
    return {"node": node, "attempt": attempt, "shared": shared, "files": files}


def run_ray(
    jobs: list[Job],
    out: Path,
    finished: Callable[[Job], None],
    address: str | None = None,
    cpus_per_run: int | None = None,
    max_retries: int = 2,
    storage: str = "auto",
    checkpoints: bool = False,
    progress_s: float = 10.0,
) -> None:
    """Run ``jobs`` as Ray tasks; call ``finished(job)`` as each one's files are in ``job.run_dir``.

    ``address``: ``auto``, ``ray://host:10001`` or ``host:6379``; ``None`` starts a local Ray
    (or uses the one this process is already connected to).
    """
    _check_options(storage, cpus_per_run, max_retries)
    if not jobs:
        return
    ray = import_ray()
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False, ignore_reinit_error=True)
    need = max(cpus_per_run or _default_cpus(job.config_text) for job in jobs)
    _check_fits(ray, need, cpus_per_run)
    monitor = _start_monitor(ray)
    probe = uuid.uuid4().hex
    write_atomic(out / PROBE, probe)
    refs = _submit(ray, jobs, monitor, probe, storage, checkpoints, cpus_per_run, max_retries)
    failed = _collect(ray, refs, monitor, finished, need, progress_s)
    if failed:
        names = ", ".join(f"{j.arm} seed {j.seed}" for j in failed)
        raise SweepFailed(
            f"{len(failed)} run(s) failed after their retries: {names}; first error: {next(iter(failed.values()))}"
        )


def _check_options(storage: str, cpus_per_run: int | None, max_retries: int) -> None:
    if storage not in STORAGE:
        raise ConfigError(f"--storage: expected one of {list(STORAGE)}, received {storage!r}")
    if cpus_per_run is not None and cpus_per_run < 1:
        raise ConfigError(f"--cpus-per-run: must be >= 1, received {cpus_per_run}")
    if max_retries < 0:
        raise ConfigError(f"--max-retries: must be >= 0, received {max_retries}")


def _start_monitor(ray: Any) -> Any:
    """The :func:`_monitor_class` actor, pinned to the driver's node."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = ray.get_runtime_context().get_node_id()
    return _monitor_class(ray).options(scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote()


def _submit(
    ray: Any,
    jobs: list[Job],
    monitor: Any,
    probe: str,
    storage: str,
    checkpoints: bool,
    cpus_per_run: int | None,
    max_retries: int,
) -> dict[Any, Job]:
    """One Ray task (:func:`_task`) per job; its object ref -> the job."""
    remote = ray.remote(_task)
    refs: dict[Any, Job] = {}
    for job in jobs:
        cpus = cpus_per_run or _default_cpus(job.config_text)
        ref = remote.options(num_cpus=cpus, max_retries=max_retries, retry_exceptions=False).remote(
            f"{job.arm}/seed{job.seed}", job.config_text, str(job.run_dir), probe, storage, checkpoints, cpus, monitor
        )
        refs[ref] = job
    return refs


def _collect(
    ray: Any, refs: dict[Any, Job], monitor: Any, finished: Callable[[Job], None], need: int, progress_s: float
) -> dict[Job, str]:
    """Wait for every task: land each finished run (:func:`_land`, then ``finished(job)``), print
    the progress every ``progress_s`` seconds; the runs that failed for good, with their errors.
    Ctrl-C cancels the tasks still pending."""
    pending, failed, done, last = list(refs), {}, 0, 0.0
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                job = refs[ref]
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    failed[job] = str(exc).strip().splitlines()[-1][:300]
                    print(f"lafite compare: {job.arm} seed {job.seed} failed: {failed[job]}", file=sys.stderr)
                    continue
                _land(ray, res, job, monitor)
                finished(job)
                done += 1
            if time.monotonic() - last > progress_s or not pending:
                last = time.monotonic()
                waiting = _waiting_for(ray, need)
                _print_progress(ray.get(monitor.snapshot.remote()), refs, pending, done, failed, waiting)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise CompareInterrupted("interrupted; the Ray tasks were cancelled, finished runs are kept") from None
    return failed


def _land(ray: Any, res: dict[str, Any], job: Job, monitor: Any) -> None:
    """A finished task's result into ``job.run_dir``: the files it sent back (driver storage) and
    ``ray.json`` (node, attempts, nodes, storage). Driver storage lands in a staging folder renamed
    into place, so a crash mid-landing leaves no half run; what the folder held before (a run
    interrupted here, which the task did not continue) is moved aside, never overwritten."""
    where = job.run_dir
    if not res["shared"]:
        where = job.run_dir.with_name(f".{job.run_dir.name}.landing")
        shutil.rmtree(where, ignore_errors=True)
        for rel, data in res["files"].items():
            dst = where / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(data)
    runs = ray.get(monitor.snapshot.remote())
    info = runs.get(f"{job.arm}/seed{job.seed}", {})
    record = {
        "executor": "ray",
        "node": res["node"],
        "attempts": info.get("attempts", res["attempt"]),
        "nodes": info.get("nodes", [res["node"]]),
        "storage": "shared" if res["shared"] else "driver",
    }
    where.mkdir(parents=True, exist_ok=True)
    write_atomic(where / "ray.json", json.dumps(record, indent=2))
    if where != job.run_dir:
        if job.run_dir.exists() and any(job.run_dir.iterdir()):
            print(f"lafite compare: {job.run_dir} held files; moved to {move_aside(job.run_dir, 'before-ray')}")
        elif job.run_dir.exists():
            job.run_dir.rmdir()
        where.rename(job.run_dir)


def _default_cpus(config_text: str) -> int:
    import yaml

    env = yaml.safe_load(config_text)["env"]
    workers = env["workers"] if isinstance(env["workers"], int) else min(2, int(env["num_envs"]))
    return min(int(workers), int(env["num_envs"])) + 1


def _check_fits(ray: Any, need: int, cpus_per_run: int | None) -> None:
    """Stop with one line when no node of the cluster has the CPUs one run asks for: Ray would
    keep such a task pending forever."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    largest = max((float(n.get("Resources", {}).get("CPU", 0)) for n in nodes), default=0.0)
    if need > largest:
        how = "--cpus-per-run" if cpus_per_run else "env.workers + 1 (the env workers and the learner)"
        raise ConfigError(
            f"each run asks Ray for {need} CPUs ({how}), but the largest of the cluster's {len(nodes)} node(s) has "
            f"{largest:g}; pass --cpus-per-run {max(1, int(largest))} (runs then share the node's CPUs), or "
            f"--set env.workers={max(1, int(largest) - 1)}"
        )


def _waiting_for(ray: Any, need: int) -> str:
    """Why runs may be pending: the free CPUs of the roomiest node are fewer than one run asks for."""
    try:
        free = max((float(v) for k, v in ray.available_resources().items() if k == "CPU"), default=0.0)
    except Exception:  # noqa: BLE001 - a progress line never stops the sweep
        return ""
    return f"pending runs wait for {need} free CPUs ({free:g} free now)" if free < need else ""


def _print_progress(
    runs: dict[str, dict[str, Any]],
    refs: dict[Any, Job],
    pending: list[Any],
    done: int,
    failed: dict[Job, str],
    waiting: str = "",
) -> None:
    retried = sum(1 for r in runs.values() if r.get("attempts", 1) > 1)
    parts = []
    for ref in pending:
        job = refs[ref]
        r = runs.get(f"{job.arm}/seed{job.seed}")
        if not r or not r.get("nodes"):
            continue
        steps, total = int(r.get("steps", 0)), int(r.get("total", 0))
        eta = ""
        if steps and total and r.get("t") and r.get("t0"):
            eta = f", ETA {(r['t'] - r['t0']) / steps * (total - steps) / 60:.0f} min"
        parts.append(f"{job.arm}/s{job.seed} on {r['nodes'][-1][:8]}: {steps}/{total}{eta}")
    status = f"lafite compare [ray]: {done} finished, {len(pending)} to go, {retried} retried, {len(failed)} failed"
    if waiting and len(parts) < len(pending):
        parts.append(waiting)
    print(status + ("; " + "; ".join(parts) if parts else ""), file=sys.stderr)


Executor = Callable[[list[Job], Path, Callable[[Job], None], int, dict[str, Any]], None]
"""``executor(jobs, out, finished, parallel, options)``: train every job into its ``run_dir`` (the
sweep directory ``out``) and call ``finished(job)`` as each one's files are there. ``parallel``
is the compare config's; ``options`` are the executor's own (``run_compare``'s ``ray_options``)."""


def _local(jobs: list[Job], out: Path, finished: Callable[[Job], None], parallel: int, options: dict[str, Any]) -> None:
    """:func:`run_local`: in turn, or in ``parallel`` processes (it has no options of its own)."""
    run_local(jobs, parallel, finished)


def _ray(jobs: list[Job], out: Path, finished: Callable[[Job], None], parallel: int, options: dict[str, Any]) -> None:
    """:func:`run_ray` with ``options`` (address, cpus_per_run, max_retries, storage, checkpoints);
    Ray places the runs itself (``parallel`` is the local executor's)."""
    run_ray(jobs, out, finished, **options)


EXECUTORS: dict[str, Executor] = {"local": _local, "ray": _ray}
"""The executors by name (``lafite compare --executor NAME``)."""
