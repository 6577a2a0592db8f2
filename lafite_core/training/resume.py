"""Resuming a run: the checkpoint written after every iteration, and making the logs match it.

``resume.pt`` is an rsl-rl checkpoint (loadable with ``OnPolicyRunner.load``) whose ``infos``
hold Lafite's state: vector steps, wall time, worker restarts, RNG states, the scheduler's and
the teacher's ``state_dict()`` and the last metrics row. docs/reliability.md says what
survives which fault.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from lafite_core.atomic import write_atomic
from lafite_core.config import Config, ConfigError, differing_keys, dump_config, flat_keys, load_config
from lafite_core.feedback.jsonl import FeedbackLog

RESUME_FILE = "resume.pt"
"""Written after every iteration: what ``--resume`` continues from."""


def usable_dir(path: str | os.PathLike[str], flag: str = "--out") -> Path:
    """``path`` as a folder to write in, or a one-line :class:`ConfigError` where it, or a folder
    above it, is a file (before anything runs, rather than a traceback when the results are made)."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise ConfigError(f"{flag} {path}: {q} is a file, not a folder; choose another path")
            break
    return p


@contextlib.contextmanager
def hold_run_dir(out: Path) -> Iterator[None]:
    """Hold run directory ``out`` (it must exist) for one run's life: an exclusive ``flock`` on the
    directory itself, released when the run ends or its process dies (``kill -9`` included). A second
    run on it, fresh or ``--resume``, is refused at once rather than writing its files beside this one's.
    Without ``fcntl`` (not on Linux or macOS) nothing is held."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(
                f"--out {out}: another lafite run is training in it now; wait for it to end (or stop it), "
                "or choose another directory"
            ) from None
        yield
    finally:
        os.close(fd)  # releases the lock


def sync_to_disk(*logs: Any) -> None:
    """Flush and fsync open log files (a file object, or a :class:`FeedbackLog`; ``None``: skipped),
    so a checkpoint written next never vouches for rows a power loss could still take."""
    for log in logs:
        if isinstance(log, FeedbackLog):
            log.sync()
        elif log is not None and not log.closed:
            log.flush()
            os.fsync(log.fileno())


def save_checkpoint(runner: Any, path: Path, infos: dict[str, Any]) -> None:
    """rsl-rl's checkpoint format (loadable with ``OnPolicyRunner.load``), written atomically."""
    saved = runner.alg.save()
    saved["iter"] = runner.current_learning_iteration
    saved["infos"] = infos
    write_torch(path, saved)


def write_torch(path: Path, obj: Any) -> None:
    """``torch.save(obj)`` to ``path`` through a temp file, fsync and a rename: never a torn file."""
    import torch

    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def rng_state() -> dict[str, Any]:
    import torch

    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def state_of(obj: Any) -> dict[str, Any]:
    fn = getattr(obj, "state_dict", None)
    return dict(fn()) if callable(fn) else {}


def load_state(obj: Any, state: dict[str, Any]) -> None:
    fn = getattr(obj, "load_state_dict", None)
    if state and callable(fn):
        fn(state)


def teacher_state(loop: Any) -> dict[str, Any]:
    """What a checkpoint keeps of the feedback loop's parts: the scheduler's, the teacher's and the
    feedback model's ``state_dict()``, and the teacher's error count (every learner saves it)."""
    return {
        "scheduler": state_of(loop.scheduler),
        "source": state_of(loop.source),
        "model": state_of(loop.model),
        "teacher_errors": loop.errors_total,
        "first_teacher_error": loop.first_error,
    }


def restore_teacher(loop: Any, saved: dict[str, Any], out: Path) -> None:
    """Put :func:`teacher_state`'s ``saved`` back; a feedback model state that does not fit is one line."""
    from lafite_core.config import ConfigError

    load_state(loop.scheduler, saved.get("scheduler", {}))
    load_state(loop.source, saved.get("source", {}))
    try:
        load_state(loop.model, saved.get("model", {}))
    except ValueError as exc:
        raise ConfigError(f"--resume {out}: {exc}") from None
    loop.errors_total = int(saved.get("teacher_errors", 0))
    loop.first_error = saved.get("first_teacher_error")


def trim_to_checkpoint(run_dir: Path, last_iteration: int, vector_steps: int) -> dict[str, int]:
    """Make ``metrics.csv`` and ``feedback.jsonl`` end where the checkpoint ends.

    Rows of iterations after ``last_iteration`` and queries at or after ``vector_steps`` (work
    done after the checkpoint, which a resumed run does again) and torn last lines are moved
    to ``metrics.discarded.csv`` / ``feedback.discarded.jsonl``, never deleted.
    """
    moved = {"metrics": 0, "feedback": 0}
    metrics = run_dir / "metrics.csv"
    if metrics.is_file():
        lines = metrics.read_text(encoding="utf-8").splitlines(keepends=True)
        keep, drop = lines[:1], list[str]()
        for line in lines[1:]:
            head = line.split(",", 1)[0]
            ok = line.endswith("\n") and head.isdigit() and int(head) <= last_iteration
            (keep if ok else drop).append(line)
        if drop:
            with open(run_dir / "metrics.discarded.csv", "a", encoding="utf-8") as fh:
                fh.writelines(lines[:1] + [d if d.endswith("\n") else d + "\n" for d in drop])
            write_atomic(metrics, "".join(keep))
        moved["metrics"] = len(drop)
    feedback = run_dir / "feedback.jsonl"
    if feedback.is_file():
        lines = feedback.read_text(encoding="utf-8").splitlines(keepends=True)
        keep, drop = [], []
        for line in lines:
            try:
                ok = line.endswith("\n") and int(json.loads(line)["step"]) < vector_steps
            except (ValueError, KeyError, TypeError):
                ok = False
            (keep if ok else drop).append(line)
        if drop:
            with open(run_dir / "feedback.discarded.jsonl", "a", encoding="utf-8") as fh:
                fh.writelines(d if d.endswith("\n") else d + "\n" for d in drop)
            write_atomic(feedback, "".join(keep))
        moved["feedback"] = len(drop)
    return moved


def extend_run(out: Path, cfg: Config) -> None:
    """A resumed run told to train for another ``train.total_steps``: ``config.yaml`` says the new
    length (the old one kept as ``config.<steps>.yaml``), and an evaluation of the shorter run is kept
    as ``eval.<steps>.json``, so neither a later ``--resume`` nor ``lafite compare`` takes the run for
    one of its old length."""
    held = load_config(out / "config.yaml").train.total_steps
    if cfg.train.total_steps == held:
        return
    write_atomic(out / f"config.{held}.yaml", (out / "config.yaml").read_text(encoding="utf-8"))
    if (out / "eval.json").is_file():
        os.replace(out / "eval.json", out / f"eval.{held}.json")
    write_atomic(out / "config.yaml", dump_config(cfg))


def resume_config(run_dir: str | os.PathLike[str], cfg: Config | None, given: str = "the config") -> Config:
    """The config of the run in ``run_dir``; ``cfg`` (if given) may differ only in ``train.total_steps``.

    ``given`` names what the user passed (``"the config"``, ``"the --set"``) in the refusal.
    """
    run = Path(run_dir)
    if not (run / RESUME_FILE).is_file():
        if not run.is_dir():
            raise ConfigError(f"--resume {run}: no such directory; give the --out directory of the run to continue")
        what = "not a run directory" if not (run / "config.yaml").is_file() else f"no {RESUME_FILE} in it"
        raise ConfigError(
            f"--resume {run}: {what} (the run stopped before its first iteration ended); "
            "start it again without --resume"
        )
    saved = load_config(run / "config.yaml")
    if cfg is None:
        return saved
    a, b = flat_keys(saved.to_dict()), flat_keys(cfg.to_dict())
    diff = [k for k in differing_keys(saved.to_dict(), cfg.to_dict()) if k != "train.total_steps"]
    if diff:
        k = diff[0]
        raise ConfigError(
            f"--resume {run}: the config differs from the run's in {diff}; e.g. {k} was {a.get(k)!r}, now "
            f"{b.get(k)!r} (only train.total_steps may change; drop {given} to use the run's own)"
        )
    done = _logged_env_steps(run)
    if cfg.train.total_steps < done:
        raise ConfigError(
            f"--resume {run}: train.total_steps={cfg.train.total_steps} is below the {done} env steps this run "
            "has logged; give at least that many, or start a new run"
        )
    return cfg


def _logged_env_steps(run: Path) -> int:
    """The ``env_steps`` of the last row of the run's ``metrics.csv`` (0 without one)."""
    import csv

    try:
        with open(run / "metrics.csv", newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        return int(float(rows[-1]["env_steps"])) if rows else 0
    except (OSError, KeyError, ValueError):
        return 0
