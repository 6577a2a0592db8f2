"""The training loop: rsl-rl's ``OnPolicyRunner`` with Lafite's end of iteration.

One PPO iteration has three named phases, as in rsl-rl's own ``learn()``:

1. :meth:`LafiteRunner.rollout`: ``num_steps_per_env`` vector steps (the env adapter asks the
   teacher and shapes the rewards); spread credits are added; returns are computed.
2. :meth:`LafiteRunner.update`: rsl-rl's PPO update.
3. :meth:`LafiteRunner.end_iteration`: rsl-rl's logger, one ``metrics.csv`` row, TensorBoard
   scalars, ``resume.pt`` and ``model_<it>.pt`` checkpoints, the progress bar, and the teacher's
   error rate (a warning; the ``feedback.max_error_rate`` stop).

What ends a run early is kept in :attr:`LafiteRunner.outcome`: a source's ``StopTraining`` (a person
pressing quit), a signal, or a failing teacher."""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import sys
import time
from typing import IO, Any

import numpy as np
from rsl_rl.runners import OnPolicyRunner

from lafite_core.config import Config, ConfigError
from lafite_core.feedback.sources import StopTraining
from lafite_core.training.grouped import check_groups, grouped_rollout
from lafite_core.training.resume import RESUME_FILE, rng_state, save_checkpoint, sync_to_disk, teacher_state
from lafite_core.training.rsl_rl_keys import runner_keys, unknown_keys
from lafite_core.training.run import Run

log = logging.getLogger("lafite.training")

ERROR_WINDOW = 5
"""Iterations over which ``feedback.max_error_rate`` and the error warning are measured."""
MIN_ERROR_QUERIES = 20
"""Fewest queries in that window before an error rate counts."""
WARN_ERROR_RATE = 0.1
"""Teacher error rate above which a run logs (once) a warning with the first error."""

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
    "worker_restarts",
    "learning_rate",
    "action_std",
    "value_loss",
    "surrogate_loss",
    "collect_s",
    "learn_s",
    "server_counts",
    "model_answers",
    "model_questions",
    "model_verdicts",
    "model_good",
    "model_bad",
    "model_neutral",
    "model_accuracy",
    "model_train_s",
    "model_predict_s",
]
"""The columns of ``metrics.csv``, one row per PPO iteration (docs/results.md explains them)."""


class Interrupted(Exception):
    """SIGINT / SIGTERM arrived: stop after the current step."""


def make_runner(env: Any, cfg: Config, log_dir: str | None, log_file: IO[str] | None) -> LafiteRunner:
    """A :class:`LafiteRunner` for ``env``; rsl-rl's complaints about ``train.rsl_rl`` become a ConfigError."""
    train_cfg = copy.deepcopy(cfg.train.rsl_rl)  # OnPolicyRunner mutates it
    with contextlib.ExitStack() as stack:
        sink = log_file or stack.enter_context(open(os.devnull, "w"))
        stack.enter_context(contextlib.redirect_stdout(sink))
        try:
            return LafiteRunner(env, train_cfg, log_dir=log_dir, device=cfg.train.device)
        except (KeyError, TypeError, ValueError, AttributeError, ImportError) as exc:
            raise ConfigError(f"train.rsl_rl: rsl-rl rejected the settings: {type(exc).__name__}: {exc}") from None


def check_rsl_rl(cfg: Config) -> None:
    """Let rsl-rl build ``train.rsl_rl``'s algorithm and networks for a tiny in-memory env, so a
    mistake there is a :class:`ConfigError` before any worker starts or any file is written; a
    runner key that rsl-rl never reads (a misspelling it would ignore) is one too."""
    unknown = unknown_keys(cfg.train.rsl_rl)
    if unknown:
        raise ConfigError(
            f"train.rsl_rl.{unknown[0]}: unknown key (rsl-rl would ignore it); valid keys are {sorted(runner_keys())}"
        )
    import torch
    from rsl_rl.env import VecEnv
    from tensordict import TensorDict

    run_device = cfg.train.device

    class SettingsProbe(VecEnv):
        num_envs, num_actions, max_episode_length, device = 1, 4, 10, run_device
        cfg: dict[str, Any] = {}
        episode_length_buf = torch.zeros(1, dtype=torch.long)

        def get_observations(self) -> TensorDict:
            return TensorDict({"policy": torch.zeros(1, 8)}, batch_size=[1])

        def step(self, actions: torch.Tensor) -> Any:  # never stepped: only the constructor runs
            raise NotImplementedError

    alg = make_runner(SettingsProbe(), cfg, None, None).alg
    check_groups(cfg, alg)
    if cfg.feedback.advice == "loss":
        if not callable(getattr(alg, "advice_update", None)) or not callable(getattr(alg, "store_advice", None)):
            raise ConfigError(
                f"feedback.advice: loss needs store_advice() and advice_update() on the algorithm, which "
                f"{type(alg).__name__} lacks; subclass lafite_core.training.ppo:LafitePPO, or use advice: reward"
            )
        if alg.actor.is_recurrent:
            raise ConfigError(
                f"feedback.advice: loss takes a feed-forward actor; train.rsl_rl.actor is recurrent "
                f"({type(alg.actor).__name__}); use an MLPModel actor, or advice: reward"
            )


class LafiteRunner(OnPolicyRunner):
    """rsl-rl's runner; :meth:`attach` gives it the run (files, teacher) before :meth:`learn`.

    The algorithm (``train.rsl_rl.algorithm.class_name``) is :class:`~lafite_core.training.ppo.LafitePPO`
    or a subclass: it provides ``policy_stats()`` and ``add_credits()``.
    """

    current_learning_iteration: int
    rollout_start: int = 0
    """The vector step the last :meth:`rollout` began at (credits and the advice weight count from it)."""

    def attach(self, run: Run, progress: Any = None, stop_flag: dict[str, str] | None = None) -> None:
        """The run this runner trains (:class:`~lafite_core.training.run.Run`: its files, loop, teacher).

        Args:
            progress: a tqdm bar, or ``None``.
            stop_flag: set by the signal handler; checked after every step.
        """
        self.run = run
        self.run_cfg, self.out, self.loop = run.cfg, run.out, run.loop
        self.metrics, self.metrics_file, self.rsl_log = run.metrics, run.metrics_file, run.rsl_log
        self.bar, self.stop_flag = progress, stop_flag if stop_flag is not None else {}
        resumed = run.resumed
        self.wall_before = float(resumed.get("wall_s", 0.0))
        self.restarts_before = int(resumed.get("worker_restarts", 0))
        self.last_row: dict[str, Any] = dict(resumed.get("last_row", {}))
        self.steps_per_iter = self.env.num_envs * self.cfg["num_steps_per_env"]
        self.outcome: dict[str, str] = {}
        """``stopped`` (a source's StopTraining), ``interrupted`` (a signal) or ``failing`` (error rate)."""
        self.errors = TeacherErrors(run.cfg, run.loop, progress)
        groups = run.cfg.env.groups
        self.groups: list[list[int]] = run.venv.worker_groups(groups) if groups > 1 else []
        """``env.groups`` > 1: the workers of each group (:mod:`lafite_core.training.grouped`)."""

    # -- the loop ------------------------------------------------------------------------------
    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """Train ``num_learning_iterations`` iterations from ``current_learning_iteration``.

        Ends early, with :attr:`outcome` set, on a source's StopTraining, a signal or a failing teacher.
        """
        import torch

        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        self.total_it = total_it
        with contextlib.redirect_stdout(self.rsl_log):
            self.logger.init_logging_writer()
        obs = self.env.get_observations().to(self.device)
        self.alg.train_mode()
        self.t_start = time.perf_counter()
        try:
            for it in range(start_it, total_it):
                t0 = time.perf_counter()
                with torch.inference_mode():
                    obs = self.rollout(obs)
                    collect = time.perf_counter() - t0
                    t1 = time.perf_counter()
                    self.alg.compute_returns(obs)
                loss = self.update()
                learn = time.perf_counter() - t1
                self.current_learning_iteration = it
                if not self.end_iteration(it, start_it, loss, collect, learn):
                    break
        except StopTraining as exc:
            # the rollout in progress is dropped; the policy is the one after the last full update
            self.outcome["stopped"] = str(exc)
            last = int(self.last_row["iteration"]) if self.last_row else 0
            if not (self.out / f"model_{last}.pt").exists():  # one of that iteration (infos too) is this policy
                save_checkpoint(self, self.out / f"model_{last}.pt", {})
        except (Interrupted, KeyboardInterrupt) as exc:
            # resume.pt already holds the last full iteration; the rollout in progress is dropped
            self.outcome["interrupted"] = str(exc) or "SIGINT"
        if self.logger.writer is not None:
            self.logger.writer.flush()
            self.logger.stop_logging_writer()

    def rollout(self, obs: Any) -> Any:
        """``num_steps_per_env`` steps of every env; returns the last observations."""
        alg, env = self.alg, self.env
        if self.groups:
            obs = grouped_rollout(self, obs, self.groups)
        for _ in range(0 if self.groups else self.cfg["num_steps_per_env"]):
            actions = alg.act(obs)
            env.policy_stats = alg.policy_stats()  # type: ignore[attr-defined]
            obs = self.record_step(*env.step(actions.to(env.device)))
        self.rollout_start = env.steps - self.cfg["num_steps_per_env"]  # type: ignore[attr-defined]
        alg.add_credits(self.loop.pop_credits(), self.rollout_start)  # type: ignore[attr-defined]
        return obs

    def record_step(self, obs: Any, rewards: Any, dones: Any, extras: dict) -> Any:
        """rsl-rl's storage and logging of the step just taken (with its advice); the observations."""
        obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
        if self.loop.advice == "loss":
            self.alg.store_advice(self.loop.last_advice_dirs)  # type: ignore[attr-defined]
        self.alg.process_env_step(obs, rewards, dones, extras)
        self.logger.process_env_step(rewards, dones, extras, None)
        if self.stop_flag:
            raise Interrupted(self.stop_flag["signal"])
        return obs

    def update(self) -> dict[str, float]:
        """rsl-rl's PPO update on the stored rollout, then (``feedback.advice: loss``) the advice pass,
        its weight annealed linearly to 0 over the run (``advice_weight`` on the first rollout); the loss dict."""
        loss = self.alg.update()
        if self.loop.advice == "loss":
            fb = self.run_cfg.feedback
            left = max(0.0, 1.0 - self.rollout_start / max(self.loop.total_steps, 1))
            loss["advice"] = self.alg.advice_update(fb.advice_weight * left, fb.advice_step)  # type: ignore[attr-defined]
        return loss

    def end_iteration(self, it: int, start_it: int, loss: dict, collect: float, learn: float) -> bool:
        """Log, write the metrics row, checkpoint, report; ``False`` when the teacher fails too often."""
        with contextlib.redirect_stdout(self.rsl_log):
            self.logger.log(
                it=it,
                start_it=start_it,
                total_it=self.total_it,
                collect_time=collect,
                learn_time=learn,
                loss_dict=loss,
                learning_rate=self.alg.learning_rate,
                action_std=self.alg.get_policy().output_std,
                rnd_weight=None,
            )
        row = self.metrics_row(it, loss, collect, learn)
        self.metrics.writerow(row)
        self.metrics_file.flush()
        if self.logger.writer is not None:
            for key in ("success_rate", "mean_env_return", "mean_feedback", "queries", "teacher_errors"):
                if row[key] != "":
                    self.logger.writer.add_scalar(f"Lafite/{key}", row[key], it)
        self.last_row = row
        self.checkpoint(it, row)
        self.report(row)
        return self.check_teacher(row)

    # -- end-of-iteration pieces -------------------------------------------------------------------
    def metrics_row(self, it: int, loss: dict, collect: float, learn: float) -> dict[str, Any]:
        """One ``metrics.csv`` row (:data:`METRICS_FIELDS`): episodes and queries since the last row."""
        eps = self.env.pop_episodes()  # type: ignore[attr-defined]
        fb = self.loop.pop_stats()
        alg = self.alg
        return {
            "iteration": it,
            "env_steps": (it + 1) * self.steps_per_iter,
            "episodes": len(eps.success),
            "success_rate": _mean([float(s) for s in eps.success]),
            "mean_env_return": _mean(eps.env_return),
            "mean_episode_length": _mean([float(x) for x in eps.length]),
            "mean_feedback": _mean(eps.feedback),
            **teacher_columns(fb),
            "steps_per_s": self.steps_per_iter / (collect + learn),
            "learning_rate": alg.learning_rate,
            "action_std": float(alg.get_policy().output_std.detach().mean()),
            "value_loss": loss.get("value", loss.get("value_function", "")),
            "surrogate_loss": loss.get("surrogate", ""),
            "collect_s": round(collect, 4),
            "learn_s": round(learn, 4),
            "wall_s": self.wall_before + time.perf_counter() - self.t_start,
            "worker_restarts": self.restarts_before + self.run.venv.restarts,
            **(self.loop.model.metrics() if self.loop.model is not None else {}),
        }

    def checkpoint(self, it: int, row: dict[str, Any]) -> None:
        """``resume.pt`` after every iteration; ``model_<it>.pt`` every ``save_interval`` and at the end.

        The metrics row and the feedback records are on disk first (fsynced): a crash in between leaves
        rows that ``--resume`` moves aside (the iteration is redone), never missing ones."""
        sync_to_disk(self.metrics_file, self.loop.log)
        infos = {"lafite": self.resume_state(row)}
        save_checkpoint(self, self.out / RESUME_FILE, infos)
        if (it + 1) % self.cfg["save_interval"] == 0 or it == self.total_it - 1:
            save_checkpoint(self, self.out / f"model_{it}.pt", infos)

    def resume_state(self, row: dict[str, Any]) -> dict[str, Any]:
        """What ``--resume`` needs besides PPO's own state (``infos["lafite"]`` of a checkpoint)."""
        return {
            "vector_steps": self.env.steps,  # type: ignore[attr-defined]
            "wall_s": row["wall_s"],
            "worker_restarts": row["worker_restarts"],
            "rng": rng_state(),
            **teacher_state(self.loop),
            "last_row": row,
        }

    def report(self, row: dict[str, Any]) -> None:
        """Advance the progress bar (success, steps per second, queries, teacher errors)."""
        if self.bar is None:
            return
        self.bar.update(self.steps_per_iter)
        sr = row["success_rate"]
        post: dict[str, Any] = {"success": f"{sr:.0%}" if sr != "" else "-"}
        post.update(sps=f"{row['steps_per_s']:.0f}", queries=row["queries"])
        if self.loop.errors_total:
            post["teacher_errors"] = self.loop.errors_total
        self.bar.set_postfix(post)

    def check_teacher(self, row: dict[str, Any]) -> bool:
        """Warn once when over 10% of the last iterations' queries failed; ``False`` (stop) above
        ``feedback.max_error_rate`` (:class:`TeacherErrors`)."""
        failing = self.errors.add(row)
        if failing:
            self.outcome["failing"] = failing
        return not failing


class TeacherErrors:
    """The teacher's error rate over the last :data:`ERROR_WINDOW` rows of ``metrics.csv``: a
    warning once above :data:`WARN_ERROR_RATE`, and the reason to stop above
    ``feedback.max_error_rate`` (every learner checks it after each row)."""

    def __init__(self, cfg: Config, loop: Any, bar: Any = None) -> None:
        self.cfg, self.loop, self.bar = cfg, loop, bar
        self.window: list[tuple[int, int]] = []
        self.warned = False

    def add(self, row: dict[str, Any]) -> str | None:
        """Count ``row``'s queries and errors; the reason to stop, or ``None``."""
        self.window = [*self.window, (int(row["queries"]), int(row["teacher_errors"]))][-ERROR_WINDOW:]
        asked, failed = sum(q for q, _ in self.window), sum(e for _, e in self.window)
        if asked < MIN_ERROR_QUERIES:
            return None
        fb = self.cfg.feedback
        if failed / asked > WARN_ERROR_RATE and not self.warned:
            self.warned = True
            msg = f"teacher {fb.source}: {failed} of the last {asked} queries failed (first error of the run: "
            msg += f"{self.loop.first_error})"
            log.warning(msg)
            if self.bar is not None:
                print(f"lafite: warning: {msg}", file=sys.stderr)
        if failed / asked > fb.max_error_rate:
            return (
                f"teacher error rate {failed / asked:.0%} over the last {len(self.window)} rows "
                f"exceeds feedback.max_error_rate {fb.max_error_rate}; first error: {self.loop.first_error}"
            )
        return None


def teacher_columns(fb: Any) -> dict[str, Any]:
    """The teacher's ``metrics.csv`` columns from the loop's ``pop_stats()`` (every learner writes them)."""
    return {
        "queries": fb.queries,
        "good": fb.good,
        "bad": fb.bad,
        "neutral": fb.neutral,
        "teacher_errors": fb.errors,
        "llm_errors": fb.usage.llm_errors,
        "prompt_tokens": fb.usage.prompt_tokens,
        "completion_tokens": fb.usage.completion_tokens,
        "tool_calls": fb.usage.tool_calls,
        "cost_usd": round(fb.usage.cost_usd, 6),
        "mean_latency_s": fb.latency_sum / fb.queries if fb.queries else "",
        "server_counts": " ".join(f"{url}={ok}/{bad}" for url, (ok, bad) in sorted(fb.servers.items())),
    }


def _mean(xs: list[float]) -> float | str:
    return float(np.mean(xs)) if xs else ""
