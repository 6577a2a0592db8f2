"""What you can do with a finished run: load its policy, re-evaluate it, record it on video.

``lafite eval RUN`` (:func:`evaluate_run`, :func:`video_run`) and ``lafite compare --clips``
use these; the training's own files are never overwritten.
"""

from __future__ import annotations

import contextlib
import copy
import glob
import inspect
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lafite_core.atomic import write_atomic
from lafite_core.config import Config, ConfigError, load_config
from lafite_core.training.resume import usable_dir
from lafite_core.training.runner import make_runner
from lafite_core.training.train import Setup, _quiet_imports, env_kwargs, resolve


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """One torch thread while a policy runs next to env workers; the caller's setting comes back."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def latest_checkpoint(run_dir: str | os.PathLike[str], suffixes: tuple[str, ...] = (".pt", ".zip")) -> Path | None:
    """The run's ``model_<n>.pt`` (PPO) or ``model_<n>.zip`` (Stable-Baselines3) with the largest ``n``."""
    found = []
    for p in glob.glob(os.path.join(run_dir, "model_*")):
        m = re.search(r"model_(\d+)(\.\w+)$", p)
        if m and m.group(2) in suffixes:
            found.append((int(m.group(1)), Path(p)))
    return max(found)[1] if found else None


@_one_thread()
def load_policy(
    run_dir: str | os.PathLike[str], pm: Any = None, stochastic: bool = False
) -> tuple[Config, Setup, Any, Path]:
    """A run's config, its setup and the inference policy of its latest checkpoint (its learner's);
    ``stochastic``: one that samples its actions, where the learner has one, with torch's generator
    seeded by ``eval.seed``."""
    _quiet_imports()
    run = Path(run_dir)
    if not (run / "config.yaml").is_file():
        what = "no config.yaml" if run.is_dir() else "it does not exist"
        raise ConfigError(f"{run}: not a run directory ({what}); pass the --out directory of `lafite train`")
    cfg = load_config(run / "config.yaml")
    # evaluation runs with the teacher off: its plugin need not be installed here
    teacherless = copy.deepcopy(cfg)
    teacherless.feedback.source = "none"
    setup = resolve(teacherless, pm)
    learner = setup.registry.learners[cfg.train.learner]
    if not stochastic:
        policy, ckpt = learner.load_policy(cfg, run, setup.task)
        return cfg, setup, policy, ckpt
    if "stochastic" not in inspect.signature(learner.load_policy).parameters:
        raise ConfigError(
            f"--stochastic: the {learner.name} learner's load_policy has no stochastic policy; evaluate without it"
        )
    policy, ckpt = learner.load_policy(cfg, run, setup.task, stochastic=True)
    import torch

    torch.manual_seed(cfg.eval.seed)  # its samples repeat from one evaluation (or video) to the next
    return cfg, setup, policy, ckpt


def ppo_policy(cfg: Config, run: Path, task: Any, stochastic: bool = False) -> tuple[Any, Path]:
    """The ``ppo`` learner's policy from the run's latest ``model_<iteration>.pt`` (``stochastic``:
    its actions sampled from the policy's Gaussian, as in training)."""
    from lafite_core.envs.vector_env import PandaVectorEnv
    from lafite_core.feedback.loop import FeedbackLoop
    from lafite_core.training.rsl_env import LafiteRslEnv

    ckpt = latest_checkpoint(run, (".pt",))
    if ckpt is None:
        why = (
            f"it stopped before its first save (every train.rsl_rl.save_interval={cfg.train.rsl_rl['save_interval']} "
            f"iterations, and at the end); continue it with: lafite train --out {run} --resume"
            if (run / "resume.pt").is_file()
            else "it has no checkpoint of its own"
        )
        raise ConfigError(f"{run}: no checkpoint model_<iteration>.pt found: {why}")
    n = min(cfg.env.num_envs, 16)
    venv = PandaVectorEnv(env_kwargs(cfg, task), n, cfg.env.workers)
    try:
        loop = FeedbackLoop(task, source=None, scheduler=None, describe=lambda t, tr: "", num_envs=n, weight=0.0)
        env = LafiteRslEnv(venv, loop, venv.horizon, cfg.train.seed, cfg.train.device)
        runner = make_runner(env, cfg, None, None)  # (it copies train.rsl_rl: the config is left as it was)
        runner.load(str(ckpt), map_location=cfg.train.device)
        policy = runner.get_inference_policy(device=cfg.train.device)
        return (lambda td: policy(td, stochastic_output=True)) if stochastic else policy, ckpt
    finally:
        venv.close()


@_one_thread()
def evaluate_run(
    run_dir: str | os.PathLike[str],
    episodes: int | None = None,
    pm: Any = None,
    output: str | os.PathLike[str] | None = None,
    stochastic: bool = False,
) -> dict[str, Any]:
    """Evaluate a run's latest checkpoint; write ``eval-<checkpoint>-<episodes>ep.json`` in the run
    (or ``output``). The training's own ``eval.json`` is never overwritten. ``stochastic``: the
    policy's actions sampled (torch's generator seeded with ``eval.seed``, so a second call repeats
    it), written to ``eval-<checkpoint>-<episodes>ep-stochastic.json``."""
    from lafite_core.training.evaluation import evaluate

    cfg, setup, policy, ckpt = load_policy(run_dir, pm, stochastic)
    kwargs = env_kwargs(cfg, setup.task)
    n_eps = cfg.eval.episodes if episodes is None else episodes
    name = f"eval-{ckpt.stem}-{n_eps}ep{'-stochastic' if stochastic else ''}.json"
    path = Path(output) if output else Path(run_dir) / name
    usable_dir(path.parent, "--output")  # checked before the episodes are run, not after
    if path.resolve() == (Path(run_dir) / "eval.json").resolve():
        raise ConfigError(f"--output {path}: that is the training's own eval.json; choose another file name")
    ev = evaluate(policy, kwargs, n_eps, cfg.eval.seed, min(cfg.env.num_envs, 16), cfg.env.workers)
    result = {**ev, "task": cfg.task, "source": cfg.feedback.source, "train_seed": cfg.train.seed}
    result.update(checkpoint=ckpt.name, policy="stochastic" if stochastic else "deterministic")
    write_atomic(path, json.dumps(result, indent=2))
    return {**result, "path": str(path)}


@_one_thread()
def video_run(
    run_dir: str | os.PathLike[str],
    path: str | os.PathLike[str] | None = None,
    episodes: int = 3,
    pm: Any = None,
    size: int | None = None,
    stochastic: bool = False,
) -> dict[str, Any]:
    """Record ``episodes`` evaluation episodes of a run's latest checkpoint (the first ones
    ``evaluate`` runs, same seeds) to ``path`` (default ``RUN/eval.mp4``; a bare file name goes into
    ``RUN/`` too, a path with a directory is used as given), ``size`` pixels square
    (default the run's ``eval.video_size``); ``stochastic`` as :func:`evaluate_run`."""
    from lafite_core.training.video import record_video

    if episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, received {episodes}")
    out = Path(path) if path else Path(run_dir) / "eval.mp4"
    if path and out.parent == Path("."):  # a bare file name: beside the run's other outputs
        out = Path(run_dir) / out
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video {out}: expected a .mp4 or .gif file name")
    cfg, setup, policy, ckpt = load_policy(run_dir, pm, stochastic)
    options = {**cfg.eval.video_options(), **({"size": size} if size else {})}
    result = record_video(policy, env_kwargs(cfg, setup.task), episodes, cfg.eval.seed, out, **options)
    return {**result, "checkpoint": ckpt.name}
