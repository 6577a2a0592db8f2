"""``lafite train``: build task, envs, teacher, scheduler and rsl-rl PPO; train; evaluate; plot.

A run directory holds ``config.yaml`` (resolved), ``metrics.csv`` (one row per PPO iteration),
``feedback.jsonl`` (one line per query), rsl-rl checkpoints ``model_<it>.pt``, TensorBoard
event files, ``eval.json`` and ``curves.png``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import glob
import json
import math
import os
import random
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from lafite_core.config import Config, ConfigError, dump_config, load_config, write_atomic
from lafite_core.feedback import FeedbackLog, FeedbackLoop
from lafite_core.plugins import Registry, collect_registry, make_plugin_manager
from lafite_core.sources import FeedbackSource, SourceContext, StopTraining
from lafite_core.tasks import TaskSpec

METRICS_FIELDS = [
    "iteration",
    "env_steps",
    "episodes",
    "success_rate",
    "mean_env_return",
    "mean_episode_length",
    "mean_feedback",
    "queries",
    "good",
    "bad",
    "neutral",
    "teacher_errors",
    "llm_errors",
    "prompt_tokens",
    "completion_tokens",
    "tool_calls",
    "cost_usd",
    "mean_latency_s",
    "steps_per_s",
    "wall_s",
    "learning_rate",
    "action_std",
    "value_loss",
    "surrogate_loss",
]


@dataclass
class Setup:
    """Everything a run is built from, resolved from a :class:`Config`."""

    cfg: Config
    task: TaskSpec
    registry: Registry
    pm: Any


def resolve(cfg: Config, pm: Any = None) -> Setup:
    """Check names against what the plugins registered; errors list the valid names."""
    pm = pm or make_plugin_manager()
    registry = collect_registry(pm)
    if cfg.task not in registry.tasks:
        raise ConfigError(f"task: unknown task {cfg.task!r}; valid tasks are {sorted(registry.tasks)}")
    src = cfg.feedback.source
    if src != "none" and src not in registry.sources:
        inactive = {p.name: p for p in getattr(pm, "lafite_inactive", [])}
        hint = f" (plugin {src!r} is installed but inactive: {inactive[src].reason})" if src in inactive else ""
        raise ConfigError(
            f"feedback.source: unknown source {src!r}{hint}; valid sources are {['none', *sorted(registry.sources)]}"
        )
    name = cfg.feedback.schedule["name"]
    if name not in registry.schedulers:
        raise ConfigError(
            f"feedback.schedule.name: unknown scheduler {name!r}; valid schedulers are {sorted(registry.schedulers)}"
        )
    return Setup(cfg, registry.tasks[cfg.task], registry, pm)


def make_source(setup: Setup, run_dir: str | None = None) -> FeedbackSource | None:
    fb = setup.cfg.feedback
    if fb.source == "none":
        return None
    ctx = SourceContext(
        tools=dict(setup.registry.tools),
        parse_verdict=lambda text: setup.pm.hook.parse_verdict(text=text),
        prompts=dict(fb.prompts),
        run_dir=run_dir,
        sources=dict(setup.registry.sources),
    )
    try:
        return setup.registry.sources[fb.source](setup.task, dict(fb.options), ctx)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc).splitlines()[0]) from None


def make_scheduler(setup: Setup) -> Any:
    options = {k: v for k, v in setup.cfg.feedback.schedule.items() if k != "name"}
    try:
        return setup.registry.schedulers[setup.cfg.feedback.schedule["name"]](setup.cfg.env.num_envs, options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc).splitlines()[0]) from None


def env_kwargs(cfg: Config, task: TaskSpec) -> dict[str, Any]:
    return {
        "task": task,
        "success_reward": cfg.env.success_reward,
        "horizon": cfg.env.horizon,
        "control_freq": cfg.env.control_freq,
    }


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _quiet_imports() -> None:
    os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def make_runner(env: Any, cfg: Config, log_dir: str | None, log_file: IO[str] | None) -> Any:
    from rsl_rl.runners import OnPolicyRunner

    train_cfg = copy.deepcopy(cfg.train.rsl_rl)  # OnPolicyRunner mutates it
    with contextlib.redirect_stdout(log_file or open(os.devnull, "w")):
        try:
            return OnPolicyRunner(env, train_cfg, log_dir=log_dir, device=cfg.train.device)
        except (KeyError, TypeError, ValueError, AttributeError, ImportError) as exc:
            raise ConfigError(f"train.rsl_rl: rsl-rl rejected the settings: {type(exc).__name__}: {exc}") from None


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    found = []
    for p in glob.glob(os.path.join(run_dir, "model_*.pt")):
        m = re.search(r"model_(\d+)\.pt$", p)
        if m:
            found.append((int(m.group(1)), Path(p)))
    return max(found)[1] if found else None


def _mean(xs: list[float]) -> float | str:
    return float(np.mean(xs)) if xs else ""


def train(
    cfg: Config, out_dir: str | os.PathLike[str], pm: Any = None, progress: bool = True, evaluate_after: bool = True
) -> dict[str, Any]:
    """Train one run into ``out_dir`` and return its ``eval.json`` content (or the last metrics row).

    Example:
        >>> from lafite_core.config import config_from_dict
        >>> cfg = config_from_dict({"train": {"total_steps": 2048}})  # doctest: +SKIP
        >>> train(cfg, "runs/demo")["success_rate"]                 # doctest: +SKIP
    """
    _quiet_imports()
    import torch

    from lafite_core.evaluation import evaluate
    from lafite_core.rsl_env import LafiteRslEnv
    from lafite_core.vector_env import PandaVectorEnv

    torch.set_num_threads(1)
    setup = resolve(cfg, pm)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    source = make_source(setup, str(out))
    scheduler = make_scheduler(setup) if source is not None else None
    write_atomic(out / "config.yaml", dump_config(cfg))
    if progress:
        print(f"lafite: training {cfg.task} with teacher {cfg.feedback.source} -> {out}", file=sys.stderr)
    seed_everything(cfg.train.seed)

    describe = setup.pm.hook.describe_scene
    fb_log = FeedbackLog(out / "feedback.jsonl")
    loop = FeedbackLoop(
        setup.task,
        source,
        scheduler,
        cfg.feedback.weight,
        cfg.feedback.reference,
        lambda task, tr: describe(task=task, transition=tr),
        fb_log,
        cfg.env.num_envs,
    )
    kwargs = env_kwargs(cfg, setup.task)
    venv = PandaVectorEnv(kwargs, cfg.env.num_envs, cfg.env.workers)
    rsl_log = open(out / "rsl_rl.log", "a", encoding="utf-8")
    metrics_path = out / "metrics.csv"
    new_file = not metrics_path.exists() or metrics_path.stat().st_size == 0
    metrics_fh = open(metrics_path, "a", encoding="utf-8", newline="")
    writer = csv.DictWriter(metrics_fh, fieldnames=METRICS_FIELDS)
    if new_file:
        writer.writeheader()
    bar = None
    last_row: dict[str, Any] = {}
    try:
        env = LafiteRslEnv(venv, loop, cfg.env.horizon, cfg.train.seed, cfg.train.device)
        runner = make_runner(env, cfg, str(out), rsl_log)
        rcfg = runner.cfg
        steps_per_iter = cfg.env.num_envs * rcfg["num_steps_per_env"]
        iterations = max(1, math.ceil(cfg.train.total_steps / steps_per_iter))
        with contextlib.redirect_stdout(rsl_log):
            runner.logger.init_logging_writer()
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=iterations * steps_per_iter, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr
            )
        alg = runner.alg
        obs = env.get_observations().to(runner.device)
        alg.train_mode()
        t_start = time.perf_counter()

        stopped: str | None = None
        try:
            for it in range(iterations):
                t0 = time.perf_counter()
                with torch.inference_mode():
                    for _ in range(rcfg["num_steps_per_env"]):
                        actions = alg.act(obs)
                        obs, rewards, dones, extras = env.step(actions.to(env.device))
                        obs, rewards, dones = obs.to(runner.device), rewards.to(runner.device), dones.to(runner.device)
                        alg.process_env_step(obs, rewards, dones, extras)
                        runner.logger.process_env_step(rewards, dones, extras, None)
                    collect = time.perf_counter() - t0
                    t1 = time.perf_counter()
                    alg.compute_returns(obs)
                loss = alg.update()
                learn = time.perf_counter() - t1
                runner.current_learning_iteration = it
                with contextlib.redirect_stdout(rsl_log):
                    runner.logger.log(
                        it=it,
                        start_it=0,
                        total_it=iterations,
                        collect_time=collect,
                        learn_time=learn,
                        loss_dict=loss,
                        learning_rate=alg.learning_rate,
                        action_std=alg.get_policy().output_std,
                        rnd_weight=None,
                    )
                eps = env.pop_episodes()
                fb = loop.pop_stats()
                row = {
                    "iteration": it,
                    "env_steps": (it + 1) * steps_per_iter,
                    "episodes": len(eps.success),
                    "success_rate": _mean([float(s) for s in eps.success]),
                    "mean_env_return": _mean(eps.env_return),
                    "mean_episode_length": _mean([float(x) for x in eps.length]),
                    "mean_feedback": _mean(eps.feedback),
                    "queries": fb.queries,
                    "good": fb.good,
                    "bad": fb.bad,
                    "neutral": fb.neutral,
                    "teacher_errors": fb.errors,
                    "llm_errors": int(fb.extra.get("llm_errors", 0)),
                    "prompt_tokens": int(fb.extra.get("prompt_tokens", 0)),
                    "completion_tokens": int(fb.extra.get("completion_tokens", 0)),
                    "tool_calls": int(fb.extra.get("tool_calls", 0)),
                    "cost_usd": round(fb.extra.get("cost_usd", 0.0), 6),
                    "mean_latency_s": fb.latency_sum / fb.queries if fb.queries else "",
                    "steps_per_s": steps_per_iter / (collect + learn),
                    "wall_s": time.perf_counter() - t_start,
                    "learning_rate": alg.learning_rate,
                    "action_std": float(alg.get_policy().output_std.detach().mean()),
                    "value_loss": loss.get("value", loss.get("value_function", "")),
                    "surrogate_loss": loss.get("surrogate", ""),
                }
                writer.writerow(row)
                metrics_fh.flush()
                if runner.logger.writer is not None:
                    for key in ("success_rate", "mean_env_return", "mean_feedback", "queries", "teacher_errors"):
                        if row[key] != "":
                            runner.logger.writer.add_scalar(f"Lafite/{key}", row[key], it)
                last_row = row
                if (it + 1) % rcfg["save_interval"] == 0 or it == iterations - 1:
                    runner.save(str(out / f"model_{it}.pt"))
                if bar is not None:
                    bar.update(steps_per_iter)
                    sr = row["success_rate"]
                    bar.set_postfix(
                        success=f"{sr:.0%}" if sr != "" else "-", sps=f"{row['steps_per_s']:.0f}", queries=fb.queries
                    )
        except StopTraining as exc:
            # the rollout in progress is dropped; the policy is the one after the last full update
            stopped = str(exc)
            runner.save(str(out / f"model_{int(last_row['iteration']) if last_row else 0}.pt"))
        if runner.logger.writer is not None:
            runner.logger.writer.flush()
            runner.logger.stop_logging_writer()
    finally:
        if bar is not None:
            bar.close()
        metrics_fh.close()
        fb_log.close()
        venv.close()
        rsl_log.close()
        if source is not None:
            source.close()

    result: dict[str, Any] = {"final_metrics": last_row}
    if stopped is not None:
        result["stopped"] = stopped
    elif evaluate_after:
        policy = runner.get_inference_policy(device=cfg.train.device)
        ev = evaluate(policy, kwargs, cfg.eval.episodes, cfg.eval.seed, min(cfg.env.num_envs, 16), cfg.env.workers)
        result = {**ev, "task": cfg.task, "source": cfg.feedback.source, "train_seed": cfg.train.seed}
        result["train_env_steps"] = last_row.get("env_steps")
        write_atomic(out / "eval.json", json.dumps(result, indent=2))
    from lafite_core.plots import plot_run

    plot_run(out / "metrics.csv", out / "curves.png", title=f"{cfg.task} / {cfg.feedback.source}")
    return result


def evaluate_run(run_dir: str | os.PathLike[str], episodes: int | None = None, pm: Any = None) -> dict[str, Any]:
    """Load a run's config and latest checkpoint; evaluate; write ``eval.json``."""
    _quiet_imports()
    import torch

    from lafite_core.evaluation import evaluate
    from lafite_core.vector_env import PandaVectorEnv

    torch.set_num_threads(1)
    run = Path(run_dir)
    if not (run / "config.yaml").is_file():
        raise ConfigError(f"{run}: not a run directory (no config.yaml); pass the --out directory of `lafite train`")
    ckpt = latest_checkpoint(run)
    if ckpt is None:
        raise ConfigError(f"{run}: no checkpoint model_<iteration>.pt found")
    cfg = load_config(run / "config.yaml")
    setup = resolve(cfg, pm)
    kwargs = env_kwargs(cfg, setup.task)
    n = min(cfg.env.num_envs, 16)

    from lafite_core.feedback import FeedbackLoop
    from lafite_core.rsl_env import LafiteRslEnv

    venv = PandaVectorEnv(kwargs, n, cfg.env.workers)
    try:
        loop = FeedbackLoop(setup.task, None, None, 0.0, cfg.feedback.reference, lambda t, tr: "", None, n)
        env = LafiteRslEnv(venv, loop, cfg.env.horizon, cfg.train.seed, cfg.train.device)
        cfg.train.rsl_rl = dict(cfg.train.rsl_rl)
        runner = make_runner(env, cfg, None, None)
        runner.load(str(ckpt), map_location=cfg.train.device)
        policy = runner.get_inference_policy(device=cfg.train.device)
    finally:
        venv.close()
    n_eps = cfg.eval.episodes if episodes is None else episodes
    ev = evaluate(policy, kwargs, n_eps, cfg.eval.seed, n, cfg.env.workers)
    result = {**ev, "task": cfg.task, "source": cfg.feedback.source, "train_seed": cfg.train.seed}
    result["checkpoint"] = ckpt.name
    write_atomic(run / "eval.json", json.dumps(result, indent=2))
    return result
