"""The runs of a sweep: a :class:`Job` per (arm, seed), how one is trained (:func:`train_job`), and the
embedded executor (:func:`run_local`). The Ray executor (:mod:`lafite_core.experiments.executors`)
runs the same jobs.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from lafite_core.atomic import write_atomic
from lafite_core.experiments.fingerprint import record_code


class CompareInterrupted(Exception):
    """A run of the sweep was stopped by SIGINT / SIGTERM or its teacher's error rate (it is resumable)."""


def train_job(config_text: str, out: str, progress: bool) -> dict[str, Any]:
    """Train (or resume) the run ``config_text`` (a resolved config.yaml) in ``out``; writes ``wall.json``.

    Returns ``eval.json``'s content and ``wall_s``; a run that did not finish raises
    :class:`CompareInterrupted` (it resumes when the sweep runs again)."""
    from lafite_core.config import config_from_dict
    from lafite_core.training.resume import RESUME_FILE, resume_config
    from lafite_core.training.train import train

    cfg = config_from_dict(yaml.safe_load(config_text))
    resume = (Path(out) / RESUME_FILE).is_file()
    if resume:
        cfg = resume_config(out, cfg)
    Path(out).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # code.json before the first step: the code that trains, even if the files change meanwhile
    result = train(cfg, out, progress=progress, resume=resume, on_start=record_code)
    if result.outcome == "interrupted":
        raise CompareInterrupted(f"{out}: interrupted by {result.reason}")
    if result.resumable:
        raise CompareInterrupted(f"{out}: stopped ({result.reason}); fix the teacher and rerun to resume")
    wall_s = time.perf_counter() - t0
    write_atomic(Path(out) / "wall.json", json.dumps({"wall_s": wall_s}))
    return {**(result.eval or {}), "wall_s": wall_s}


@dataclass(frozen=True)
class Job:
    """One (arm, seed) run of a sweep: where it goes and its resolved ``config.yaml`` text."""

    arm: str
    seed: int
    run_dir: Path
    config_text: str


def run_local(jobs: list[Job], parallel: int, finished: Callable[[Job], None]) -> None:
    """The embedded executor: the runs in turn (with an ETA), or in ``parallel`` spawned processes."""
    t_start = time.perf_counter()
    if parallel == 1:
        for k, job in enumerate(jobs):
            eta = ""
            if k:
                per = (time.perf_counter() - t_start) / k
                eta = f", ETA {per * (len(jobs) - k) / 60:.0f} min"
            print(f"lafite compare: [{k + 1}/{len(jobs)}] {job.arm} seed {job.seed}{eta}", file=sys.stderr)
            train_job(job.config_text, str(job.run_dir), True)
            finished(job)
    elif jobs:
        import multiprocessing as mp

        with ProcessPoolExecutor(parallel, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(train_job, j.config_text, str(j.run_dir), False): j for j in jobs}
            for k, fut in enumerate(futures):
                job = futures[fut]
                fut.result()
                finished(job)
                print(f"lafite compare: [{k + 1}/{len(jobs)}] {job.arm} seed {job.seed} done", file=sys.stderr)


def move_aside(path: Path, why: str) -> Path:
    """Rename ``path`` to ``<name>.<why>-<time>`` beside it (never deleted) and return the new path."""
    stamp = f"{path.name}.{why}-{datetime.now():%Y%m%d-%H%M%S}"
    aside, n = path.with_name(stamp), 1
    while aside.exists():  # another moved aside in the same second
        n += 1
        aside = path.with_name(f"{stamp}-{n}")
    path.rename(aside)
    return aside
