"""``lafite train``: build task, envs, teacher, scheduler and learner (``train.learner``); train; evaluate; plot.

A run directory holds ``config.yaml`` (resolved), ``metrics.csv`` (one row per PPO iteration),
``feedback.jsonl`` (one line per query), ``resume.pt`` (after every iteration, for ``--resume``:
:mod:`lafite_core.training.resume`), rsl-rl checkpoints ``model_<it>.pt``, TensorBoard event files,
``eval.json`` and ``curves.png``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import random
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from lafite_core.atomic import write_atomic
from lafite_core.config import Config, ConfigError, dump_config
from lafite_core.feedback.loop import FeedbackLog, FeedbackLoop, probe_query
from lafite_core.feedback.sources import TeacherUnavailable, set_run_stopping
from lafite_core.training.questions import say_answered, say_questions
from lafite_core.training.resume import (
    RESUME_FILE,
    extend_run,
    hold_run_dir,
    restore_teacher,
    rng_state,
    save_checkpoint,
    set_rng_state,
    teacher_state,
    trim_to_checkpoint,
)
from lafite_core.training.run import Run, RunResult
from lafite_core.training.run_setup import (
    Setup,
    check_run_config,
    check_sources,
    env_kwargs,
    make_model,
    make_scheduler,
    make_source,
    resolve,
)
from lafite_core.training.runner import METRICS_FIELDS, make_runner

__all__ = [
    "Run",
    "RunResult",
    "Setup",
    "check_run_config",
    "env_kwargs",
    "finish_run",
    "make_scheduler",
    "make_source",
    "resolve",
    "seed_everything",
    "train",
    "train_ppo",
]


def csv_header(path: Path) -> list[str]:
    with open(path, encoding="utf-8", newline="") as fh:
        return next(csv.reader(fh), [])


def open_metrics(out: Path, files: contextlib.ExitStack, fields: list[str]) -> tuple[csv.DictWriter, Any]:
    """``metrics.csv`` opened to append (closed with ``files``), its header written when new; a run
    started by an older Lafite keeps its own columns (new ones are left out, never misaligned)."""
    path = out / "metrics.csv"
    new_file = not path.exists() or path.stat().st_size == 0
    fh = files.enter_context(open(path, "a", encoding="utf-8", newline=""))
    writer = csv.DictWriter(fh, fieldnames=fields if new_file else csv_header(path) or fields, extrasaction="ignore")
    if new_file:
        writer.writeheader()
    return writer, fh


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _quiet_imports() -> None:
    os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
    os.environ.setdefault("OMP_NUM_THREADS", "1")


@contextlib.contextmanager
def stop_on_signals() -> Iterator[dict[str, str]]:
    """First SIGINT/SIGTERM sets a flag (checked every step); a second one stops at once."""
    flag: dict[str, str] = {}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if flag:
            raise KeyboardInterrupt
        flag["signal"] = name
        set_run_stopping(True)  # a person's open question ends neutral
        print(f"lafite: {name}: stopping after this step (send it again to stop at once)", file=sys.stderr)

    set_run_stopping(False)
    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        set_run_stopping(False)  # after the handlers: a late signal cannot leave it set for the next run


def train(
    cfg: Config,
    out_dir: str | os.PathLike[str],
    pm: Any = None,
    progress: bool = True,
    evaluate_after: bool = True,
    resume: bool = False,
    on_start: Callable[[Path], None] | None = None,
) -> RunResult:
    """Train one run into ``out_dir``; how it ended and its evaluation (:class:`RunResult`).

    ``on_start(out_dir)`` is called once the config is checked and ``config.yaml`` written, before
    the first step (``lafite train`` and ``lafite compare`` record ``code.json`` there).

    The phases: build (teacher, its start-up check, scheduler, feedback loop, envs, runner), learn
    (:class:`~lafite_core.training.runner.LafiteRunner`), finish (evaluation, ``eval.json``, plots).

    With ``resume=True`` the run in ``out_dir`` continues from its ``resume.pt`` (written after
    every iteration): PPO state, iteration, RNG, scheduler and teacher state. SIGINT / SIGTERM
    stop after the current step; the result's ``outcome`` is then ``interrupted`` and its ``reason``
    the signal's name.

    Example:
        >>> from lafite_core.config import config_from_dict
        >>> cfg = config_from_dict({"train": {"total_steps": 2048}})  # doctest: +SKIP
        >>> train(cfg, "runs/demo").success_rate                    # doctest: +SKIP
    """
    _quiet_imports()
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks, cores busy with env workers; the caller's setting comes back
    out = Path(out_dir)
    created = not out.exists()
    try:
        setup = resolve(cfg, pm)
        check_sources(setup)
        learner = setup.registry.learners[cfg.train.learner]
        learner.verify(cfg)
        out.mkdir(parents=True, exist_ok=True)
        with hold_run_dir(out):  # one run at a time in a directory
            return learner.train(setup, out, progress, evaluate_after, resume, on_start)
    except (ConfigError, TeacherUnavailable):
        if created:  # a config mistake or a teacher that cannot answer leaves no empty run directory behind
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    finally:
        torch.set_num_threads(threads)


def train_ppo(
    setup: Setup,
    out: Path,
    progress: bool,
    evaluate_after: bool,
    resume: bool,
    on_start: Callable[[Path], None] | None = None,
) -> RunResult:
    """The ``ppo`` learner's run (:mod:`lafite_core.training.learners`): rsl-rl's PPO through
    :class:`~lafite_core.training.runner.LafiteRunner`."""
    cfg = setup.cfg
    state = _load_resume(cfg, out, progress) if resume else None
    with contextlib.ExitStack() as files:
        source, scheduler = start_run(setup, out, resume, on_start, files)
        if progress:
            verb = "resuming" if resume else "training"
            print(f"lafite: {verb} {cfg.task} with teacher {cfg.feedback.source} -> {out}", file=sys.stderr)
        seed_everything(cfg.train.seed)
        run = _build_run(setup, out, source, scheduler, state, files)
        iterations, start_it = _plan(run, state, progress)
        # a person answering in this terminal gets a clean screen: no bar over the questions
        bar = _progress_bar(run, iterations, start_it, files) if progress and not owns_terminal(source) else None
        with stop_on_signals() as flag:
            run.runner.attach(run, bar, flag)
            run.runner.current_learning_iteration = start_it
            run.runner.learn(max(0, iterations - start_it))
        files.pop_all().close()  # the envs and the teacher are done before the evaluation starts
    return _finish(cfg, out, run, evaluate_after)


def _load_resume(cfg: Config, out: Path, progress: bool) -> dict[str, Any]:
    """``resume.pt``, with the metrics rows and feedback records written after it moved aside."""
    import torch

    if not (out / RESUME_FILE).is_file():
        raise ConfigError(f"--resume {out}: no {RESUME_FILE}; start the run again without --resume")
    # on the CPU: Lafite's part holds RNG states, which torch restores from CPU tensors only (the
    # networks are loaded onto train.device by runner.load)
    state: dict[str, Any] = torch.load(out / RESUME_FILE, weights_only=False, map_location="cpu")
    moved = trim_to_checkpoint(out, int(state["iter"]), int(state["infos"]["lafite"]["vector_steps"]))
    if any(moved.values()) and progress:
        print(
            f"lafite: resuming after iteration {state['iter']}; moved {moved['metrics']} metrics row(s) and "
            f"{moved['feedback']} feedback record(s) written after it to *.discarded.*",
            file=sys.stderr,
        )
    return state


def start_run(
    setup: Setup, out: Path, resume: bool, on_start: Callable[[Path], None] | None, files: Any
) -> tuple[Any, Any]:
    """Every learner's start: the teacher built and checked (:func:`build_teacher`), ``config.yaml``
    written (a fresh run), ``on_start(out)`` called. Returns the source and its scheduler."""
    source, scheduler = build_teacher(setup, out, files)
    if resume:
        extend_run(out, setup.cfg)  # (a length the user changed)
    else:
        write_atomic(out / "config.yaml", dump_config(setup.cfg))
    if on_start is not None:
        on_start(out)
    return source, scheduler


def build_teacher(setup: Setup, out: Path, files: contextlib.ExitStack) -> tuple[Any, Any]:
    """The source (closed with ``files``) and its scheduler; the source's start-up check. (A config
    error leaves no run directory behind: :func:`train` made ``out`` and removes it if still empty.)"""
    cfg = setup.cfg
    source = make_source(setup, str(out))
    if source is not None:  # closed however the run ends from here (a web teacher's port, a terminal)
        files.callback(source.close)
    scheduler = make_scheduler(setup) if source is not None else None
    setup.model = make_model(setup)
    if source is not None:
        if cfg.feedback.check:
            describe = setup.pm.hook.describe_scene
            source.check(probe_query(setup.task, lambda task, tr: describe(task=task, transition=tr)))
    return source, scheduler


def build_loop_and_envs(
    setup: Setup, out: Path, source: Any, scheduler: Any, files: contextlib.ExitStack
) -> tuple[FeedbackLoop, Any, dict[str, Any]]:
    """What every learner trains through (closed with ``files``): ``feedback.jsonl`` and the
    feedback loop, the :class:`~lafite_core.envs.vector_env.PandaVectorEnv`, and its env arguments."""
    from lafite_core.envs.vector_env import PandaVectorEnv

    cfg = setup.cfg
    describe = setup.pm.hook.describe_scene
    fb_log = FeedbackLog(out / "feedback.jsonl")
    files.callback(fb_log.close)
    loop = FeedbackLoop.from_config(
        cfg, setup.task, source, scheduler, lambda task, tr: describe(task=task, transition=tr), fb_log, setup.model
    )
    files.callback(loop.close)
    kwargs = env_kwargs(cfg, setup.task, source)
    venv = PandaVectorEnv(
        kwargs, cfg.env.num_envs, cfg.env.workers, cfg.env.max_worker_restarts, stagger=cfg.env.stagger
    )
    files.callback(venv.close)
    return loop, venv, kwargs


def _build_run(
    setup: Setup, out: Path, source: Any, scheduler: Any, state: dict[str, Any] | None, files: contextlib.ExitStack
) -> Run:
    """Feedback log and loop, vector env, metrics file, rsl-rl env adapter and runner (closed with ``files``)."""
    from lafite_core.training.rsl_env import LafiteRslEnv

    cfg = setup.cfg
    loop, venv, kwargs = build_loop_and_envs(setup, out, source, scheduler, files)
    rsl_log = files.enter_context(open(out / "rsl_rl.log", "a", encoding="utf-8"))
    writer, metrics_fh = open_metrics(out, files, METRICS_FIELDS)
    resumed = state["infos"]["lafite"] if state else {}
    start_it = int(state["iter"]) + 1 if state else 0
    # a resumed run starts fresh episodes (the interrupted ones are gone) with new seeds
    env = LafiteRslEnv(venv, loop, venv.horizon, cfg.train.seed + 104_729 * start_it, cfg.train.device)
    env.steps = int(resumed.get("vector_steps", 0))
    runner = make_runner(env, cfg, str(out), rsl_log)
    return Run(cfg, out, source, scheduler, loop, venv, kwargs, env, runner, writer, metrics_fh, rsl_log, resumed)


def _plan(run: Run, state: dict[str, Any] | None, progress: bool) -> tuple[int, int]:
    """Iterations of the run and the first one; restores a resumed run's state, or checkpoints the
    fresh one before its first rollout. Says the rounding and the question count at start."""
    cfg, runner, loop, source, scheduler = run.cfg, run.runner, run.loop, run.source, run.scheduler
    out, steps = run.out, runner.cfg["num_steps_per_env"]
    steps_per_iter = cfg.env.num_envs * steps
    iterations = max(1, math.ceil(cfg.train.total_steps / steps_per_iter))
    loop.total_steps = iterations * steps
    if progress and not state and iterations * steps_per_iter != cfg.train.total_steps:
        print(
            f"lafite: train.total_steps {cfg.train.total_steps} rounds up to {iterations} PPO iterations of "
            f"{steps_per_iter} env steps ({cfg.env.num_envs} envs x {steps}) = {iterations * steps_per_iter} env steps",
            file=sys.stderr,
        )
    if not state and source is not None:
        say_questions(cfg, source, scheduler, iterations * steps, loop.model, say=progress)
    if state:
        resumed = run.resumed
        runner.load(str(out / RESUME_FILE), map_location=cfg.train.device)
        set_rng_state(resumed["rng"])
        restore_teacher(loop, resumed, out)
        if source is not None:
            say_answered(cfg, out, source, scheduler, iterations * steps, loop.model, say=progress)
        return iterations, int(state["iter"]) + 1
    # a checkpoint "after iteration -1": a run stopped (quit, Ctrl-C, kill) during its first
    # iteration can be resumed too, and the resumed run replays the fresh one
    runner.current_learning_iteration = -1
    start = {"vector_steps": 0, "wall_s": 0.0, "worker_restarts": 0, "rng": rng_state(), "last_row": {}}
    start.update(teacher_state(loop))
    save_checkpoint(runner, out / RESUME_FILE, {"lafite": start})
    return iterations, 0


def _progress_bar(run: Run, iterations: int, start_it: int, files: contextlib.ExitStack) -> Any:
    from tqdm import tqdm

    per_iter = run.cfg.env.num_envs * run.runner.cfg["num_steps_per_env"]
    bar = tqdm(
        total=iterations * per_iter,
        initial=min(start_it, iterations) * per_iter,
        unit="step",
        unit_scale=True,
        dynamic_ncols=True,
        file=sys.stderr,
    )
    files.callback(bar.close)
    return bar


def _finish(cfg: Config, out: Path, run: Run, evaluate_after: bool) -> RunResult:
    runner = run.runner
    policy = lambda: runner.get_inference_policy(device=cfg.train.device)  # noqa: E731
    return finish_run(cfg, out, runner.last_row, runner.outcome, policy, run.env_kwargs, run.loop, evaluate_after)


def finish_run(
    cfg: Config,
    out: Path,
    last_row: dict[str, Any],
    outcome: dict[str, str],
    policy_of: Callable[[], Any],
    kwargs: dict[str, Any],
    loop: FeedbackLoop,
    evaluate_after: bool,
) -> RunResult:
    """The result: why it stopped early (``outcome``: ``failing`` / ``interrupted`` / ``stopped``), or
    the evaluation of ``policy_of()`` (``eval.json``, optionally ``eval.mp4``); plots. Every learner ends so."""
    from lafite_core.training.evaluation import evaluate

    result = RunResult("trained", last_row, teacher_errors=loop.errors_total, first_teacher_error=loop.first_error)
    if "failing" in outcome:
        return replace(result, outcome="failing", reason=outcome["failing"], resumable=True)
    if "interrupted" in outcome:
        resumable = (out / RESUME_FILE).is_file()
        return replace(result, outcome="interrupted", reason=outcome["interrupted"], resumable=resumable)
    if "stopped" in outcome:
        result = replace(result, outcome="stopped", reason=outcome["stopped"])
    elif evaluate_after:
        policy = policy_of()
        ev = evaluate(policy, kwargs, cfg.eval.episodes, cfg.eval.seed, min(cfg.env.num_envs, 16), cfg.env.workers)
        ev = {**ev, "task": cfg.task, "source": cfg.feedback.source, "train_seed": cfg.train.seed}
        ev["train_env_steps"] = last_row.get("env_steps")
        ev.update(teacher_errors=loop.errors_total, first_teacher_error=loop.first_error)
        write_atomic(out / "eval.json", json.dumps(ev, indent=2))
        result = replace(result, outcome="evaluated", eval=ev)
        if cfg.eval.video:
            from lafite_core.training.video import record_video

            kw = cfg.eval.video_options()
            record_video(policy, kwargs, cfg.eval.video_episodes, cfg.eval.seed, out / "eval.mp4", **kw)
    from lafite_core.training.plots import plot_run

    plot_run(out / "metrics.csv", out / "curves.png", title=f"{cfg.task} / {cfg.feedback.source}")
    return result


def owns_terminal(source: Any) -> bool:
    return bool(getattr(source, "owns_terminal", False))
