"""An off-policy learner's run (:mod:`lafite_core.training.offpolicy` says what it writes): the teacher
and the envs built as for PPO, the model new or restored from ``resume.pt``, and :class:`LafiteCallback`,
SB3's callback that writes Lafite's ``metrics.csv`` rows and checkpoints."""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecNormalize

from lafite_core.config import Config, ConfigError
from lafite_core.feedback.sources import StopTraining
from lafite_core.feedback.track import anchor_size
from lafite_core.training.offpolicy import (
    ALGORITHMS,
    EXTRA_FIELDS,
    OffPolicyOptions,
    algorithm_class,
    grow_replay,
    norm_bytes,
    offpolicy_settings,
    policy_of,
    save_zip,
)
from lafite_core.training.resume import (
    RESUME_FILE,
    restore_teacher,
    rng_state,
    set_rng_state,
    state_of,
    sync_to_disk,
    teacher_state,
    write_torch,
)
from lafite_core.training.run_setup import Setup
from lafite_core.training.runner import METRICS_FIELDS, TeacherErrors, _mean, teacher_columns


def train_offpolicy(
    setup: Setup, out: Path, progress: bool, evaluate_after: bool, resume: bool, on_start: Any = None
) -> Any:
    """An off-policy learner's run into ``out``: build, learn, finish (evaluation, plots)."""
    from lafite_core.training.train import finish_run, open_metrics, seed_everything, start_run, stop_on_signals

    cfg = setup.cfg
    opts, kwargs = offpolicy_settings(cfg)
    state = _load_resume(out, progress) if resume else None
    vector_steps = math.ceil(cfg.train.total_steps / cfg.env.num_envs)
    with contextlib.ExitStack() as files:
        source, scheduler = start_run(setup, out, resume, on_start, files)
        _say_start(cfg, out, vector_steps, resume, progress)
        seed_everything(cfg.train.seed)
        lafite = state["lafite"] if state else {}
        loop, env, kw = _build_env(setup, out, source, scheduler, int(lafite.get("vector_steps", 0)), files, opts)
        loop.total_steps = vector_steps
        writer, metrics_fh = open_metrics(out, files, METRICS_FIELDS + EXTRA_FIELDS)
        norm = _normalizer(env, opts, state)
        learned = norm if norm is not None else env
        model = _restore(cfg, out, state, learned, loop) if state else _new_model(cfg, kwargs, learned, opts, loop)
        grow_replay(model, kwargs["buffer_size"])  # (an extended run's: a longer total_steps)
        if not state and source is not None:
            from lafite_core.training.questions import say_questions

            say_questions(cfg, source, scheduler, vector_steps, loop.model, say=progress)
        bar = _progress_bar(cfg, source, vector_steps, model.num_timesteps, progress, files)
        hooks = LafiteCallback(model, env, cfg, out, opts, (writer, metrics_fh), lafite, bar)
        if not state:
            hooks.checkpoint()  # a run stopped before its first checkpoint can be resumed too
        with stop_on_signals() as flag:
            hooks.flag = flag
            hooks.learn(vector_steps * cfg.env.num_envs)
        files.pop_all().close()  # the envs and the teacher are done before the evaluation starts
    if norm is not None:
        norm.training = False
    return finish_run(cfg, out, hooks.last_row, hooks.outcome, lambda: policy_of(model, norm), kw, loop, evaluate_after)


def _say_start(cfg: Config, out: Path, vector_steps: int, resume: bool, progress: bool) -> None:
    if not progress:
        return
    verb = "resuming" if resume else "training"
    who = f"teacher {cfg.feedback.source}, learner {cfg.train.learner}"
    print(f"lafite: {verb} {cfg.task} with {who} -> {out}", file=sys.stderr)
    n = cfg.env.num_envs
    if vector_steps * n != cfg.train.total_steps and not resume:
        print(
            f"lafite: train.total_steps {cfg.train.total_steps} rounds up to {vector_steps} steps of {n} envs "
            f"= {vector_steps * n} env steps",
            file=sys.stderr,
        )


def _build_env(
    setup: Setup,
    out: Path,
    source: Any,
    scheduler: Any,
    steps: int,
    files: contextlib.ExitStack,
    opts: OffPolicyOptions,
) -> tuple[Any, Any, dict[str, Any]]:
    """The feedback loop and the vector env, as PPO's, and SB3's view of both (closed with ``files``)."""
    from lafite_core.sb3 import LafiteVecEnv
    from lafite_core.training.train import build_loop_and_envs
    from lafite_core.wrappers import Teacher

    loop, venv, kw = build_loop_and_envs(setup, out, source, scheduler, files)
    teacher = Teacher.from_parts(loop, setup.cfg.feedback.source, steps)
    return loop, LafiteVecEnv(venv, teacher=teacher, observe_anchor=opts.critic_anchor), kw


def _normalizer(env: Any, opts: OffPolicyOptions, state: dict[str, Any] | None) -> Any:
    """SB3's ``VecNormalize`` over ``env`` (observations only), its statistics restored on resume."""
    if not opts.obs_normalization:
        return None
    if state and state.get("obs_norm"):
        import pickle

        norm = pickle.loads(state["obs_norm"])
        norm.set_venv(env)
        return norm
    return VecNormalize(env, norm_obs=True, norm_reward=False)


def _new_model(cfg: Config, kwargs: dict[str, Any], env: Any, opts: OffPolicyOptions, loop: Any) -> Any:
    algo = algorithm_class(cfg.train.learner)
    policy: Any = "MlpPolicy"
    if opts.critic_anchor:
        policy = _critic_anchor_policy(cfg.train.learner)
        task_obs = env.observation_space.shape[0] - anchor_size(loop.task)  # the actor's part
        extra = {"actor_obs": task_obs, "share_features_extractor": False}
        kwargs = {**kwargs, "policy_kwargs": {**(kwargs.get("policy_kwargs") or {}), **extra}}
    try:
        return algo(policy, env, seed=cfg.train.seed, device=cfg.train.device, **kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"train.options: {ALGORITHMS[cfg.train.learner].title} rejected the settings: {exc}"
        ) from None


def _critic_anchor_policy(learner: str) -> type:
    """The policy class of ``learner`` with the actor on the task's observation (:mod:`.sac_policy`)."""
    if learner == "sac":
        from lafite_core.training.sac_policy import CriticAnchorPolicy

        return CriticAnchorPolicy
    from lafite_core.training import sac_contrib_policies as contrib

    return {"tqc": contrib.TQCCriticAnchorPolicy, "crossq": contrib.CrossQCriticAnchorPolicy}[learner]


def _restore(cfg: Config, out: Path, state: dict[str, Any], env: Any, loop: Any) -> Any:
    """The model, its replay buffer, the RNGs, the scheduler's, the teacher's and the feedback model's state."""
    lafite = state["lafite"]
    model = algorithm_class(cfg.train.learner).load(io.BytesIO(state["sb3"]), env=env, device=cfg.train.device)
    model.load_replay_buffer(io.BytesIO(state["replay"]))
    set_rng_state(lafite["rng"])
    restore_teacher(loop, lafite, out)
    if "action_rng" in lafite:  # SB3's load reseeded the warm-up's random actions from the start
        model.action_space.np_random.bit_generator.state = lafite["action_rng"]
    # a resumed run starts fresh episodes (the interrupted ones are gone) with new seeds
    env.seed(cfg.train.seed + 104_729 * int(lafite["vector_steps"]))
    return model


def _progress_bar(
    cfg: Config, source: Any, vector_steps: int, done: int, progress: bool, files: contextlib.ExitStack
) -> Any:
    from lafite_core.training.train import owns_terminal

    if not progress or owns_terminal(source):  # a person answering in this terminal: no bar over the questions
        return None
    from tqdm import tqdm

    total = vector_steps * cfg.env.num_envs
    bar = tqdm(total=total, initial=done, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr)
    files.callback(bar.close)
    return bar


def _load_resume(out: Path, progress: bool) -> dict[str, Any]:
    """``resume.pt``; the metrics rows and feedback records written after it move aside; says how
    many env steps are done again."""
    import torch

    from lafite_core.training.resume import trim_to_checkpoint

    if not (out / RESUME_FILE).is_file():
        raise ConfigError(f"--resume {out}: no {RESUME_FILE}; start the run again without --resume")
    state: dict[str, Any] = torch.load(out / RESUME_FILE, weights_only=False)
    lafite = state["lafite"]
    last = _last_env_steps(out)
    moved = trim_to_checkpoint(out, int(lafite["rows"]) - 1, int(lafite["vector_steps"]))
    if progress:
        redo = max(0, last - int(lafite["env_steps"]))
        print(
            f"lafite: resuming from the checkpoint at env step {lafite['env_steps']}: {redo} env steps logged "
            f"after it are done again ({moved['metrics']} metrics row(s) and {moved['feedback']} feedback "
            "record(s) moved to *.discarded.*)",
            file=sys.stderr,
        )
    return state


def _last_env_steps(out: Path) -> int:
    """The env steps of the last whole ``metrics.csv`` row (0 without one)."""
    path = out / "metrics.csv"
    if not path.is_file():
        return 0
    with open(path, encoding="utf-8", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if (r.get("env_steps") or "").isdigit()]
    return int(rows[-1]["env_steps"]) if rows else 0


class _Stop(Exception):
    """Raised by the callback to end SB3's ``learn`` at once (a signal, after its checkpoint; a failing teacher)."""


class LafiteCallback(BaseCallback):
    """Episodes from each step's ``info["lafite"]``; at the start of a rollout (the last step stored
    and trained on: a consistent state) a ``metrics.csv`` row every ``log_every`` env steps, a
    checkpoint every ``checkpoint_every`` and on a signal (then training stops at once)."""

    def __init__(self, model: Any, env: Any, cfg: Config, out: Path, opts: OffPolicyOptions, metrics: tuple[Any, Any],
                 resumed: dict[str, Any], bar: Any) -> None:  # fmt: skip
        from torch.utils.tensorboard import SummaryWriter

        super().__init__()
        self.env, self.loop, self.out, self.opts = env, env.feedback.teacher.loop, out, opts
        (self.writer, self.fh), self.bar = metrics, bar
        self.rows = int(resumed.get("rows", 0))
        self.last_row: dict[str, Any] = dict(resumed.get("last_row", {}))
        self.outcome: dict[str, str] = {}
        self.flag: dict[str, str] = {}
        self.errors = TeacherErrors(cfg, self.loop, bar)
        self.wall_before = float(resumed.get("wall_s", 0.0))
        self.restarts_before = int(resumed.get("worker_restarts", 0))
        self.t_start = self.t_mark = time.perf_counter()
        self.collect_s = self.learn_s = 0.0
        self.row_steps = model.num_timesteps
        self.next_row = (model.num_timesteps // opts.log_every + 1) * opts.log_every
        self.next_ckpt = (model.num_timesteps // opts.checkpoint_every + 1) * opts.checkpoint_every
        n = env.num_envs
        self.ret, self.fb, self.len = np.zeros(n), np.zeros(n), np.zeros(n, dtype=int)
        self.eps: dict[str, list[float]] = {"success": [], "return": [], "feedback": [], "length": []}
        self.teacher_state = self._teacher_state()
        self.tb = SummaryWriter(log_dir=str(out))
        self.init_callback(model)

    def _teacher_state(self) -> dict[str, Any]:
        """The scheduler's state between two steps: a quit raised inside a step is checkpointed
        with it, not with the half-taken step's (the scheduler has chosen that step's questions)."""
        return {"scheduler": copy.deepcopy(state_of(self.loop.scheduler))}

    def learn(self, total: int) -> None:
        """The model's ``learn`` to ``total`` env steps; how it ended goes to :attr:`outcome`."""
        # SB3's own logger would make an empty /tmp/SB3-<time> folder per run: one that writes nowhere
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        try:
            # log_interval None: SB3 never clears its logged losses, and each row reads the latest
            self.model.learn(total - self.model.num_timesteps, callback=self, reset_num_timesteps=False,
                             log_interval=None)  # type: ignore[arg-type]  # fmt: skip
            self.row()  # every step trained: the last row, the last checkpoint
            self.checkpoint()
        except _Stop:
            pass
        except StopTraining as exc:  # a person quit, or a signal before a step: keep every answer (resumable)
            self.outcome.update({"interrupted": self.flag["signal"]} if self.flag else {"stopped": str(exc)})
            self.checkpoint(self.teacher_state)
        except KeyboardInterrupt:  # a second signal: resume.pt holds the last checkpoint
            self.outcome["interrupted"] = self.flag.get("signal", "SIGINT")
        finally:
            self.tb.close()

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        for i, info in enumerate(infos):
            self.ret[i] += info["lafite"]["task_reward"]
            self.fb[i] += info["lafite"]["feedback"]
            self.len[i] += 1
            if dones[i]:
                ended = (info.get("is_success", False), self.ret[i], self.fb[i], self.len[i])
                for key, value in zip(self.eps, ended):
                    self.eps[key].append(float(value))
                self.ret[i] = self.fb[i] = self.len[i] = 0
        self.teacher_state = self._teacher_state()  # SB3 stores this step's transitions next: a quit in
        return True  # the next step is checkpointed with them and this scheduler state (any train_freq)

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        self.learn_s += now - self.t_mark
        self.t_mark = now
        steps = self.model.num_timesteps
        if steps >= self.next_row:
            self.row()
        if self.outcome.get("failing"):  # resumably: the answers since the last checkpoint are kept
            self.checkpoint()
            raise _Stop
        if self.flag:
            self.outcome["interrupted"] = self.flag["signal"]
            self.checkpoint()
            raise _Stop
        if steps >= self.next_ckpt:
            self.checkpoint()

    def _on_rollout_end(self) -> None:
        now = time.perf_counter()
        self.collect_s += now - self.t_mark
        self.t_mark = now

    def row(self) -> None:
        """One ``metrics.csv`` row: the episodes and queries since the last one."""
        steps, loop = self.model.num_timesteps, self.loop
        if steps <= self.row_steps:
            return
        logged = self.model.logger.name_to_value
        eps, self.eps = self.eps, {k: [] for k in self.eps}
        seconds = self.collect_s + self.learn_s
        row = {
            "iteration": self.rows,
            "env_steps": steps,
            "episodes": len(eps["success"]),
            "success_rate": _mean(eps["success"]),
            "mean_env_return": _mean(eps["return"]),
            "mean_episode_length": _mean(eps["length"]),
            "mean_feedback": _mean(eps["feedback"]),
            **teacher_columns(loop.pop_stats()),
            "steps_per_s": (steps - self.row_steps) / seconds if seconds else "",
            "learning_rate": logged.get("train/learning_rate", ""),
            "value_loss": logged.get("train/critic_loss", ""),
            "surrogate_loss": logged.get("train/actor_loss", ""),
            "collect_s": round(self.collect_s, 4),
            "learn_s": round(self.learn_s, 4),
            "wall_s": self.wall_before + time.perf_counter() - self.t_start,
            "worker_restarts": self.restarts_before + self.env.venv.restarts,
            **(loop.model.metrics() if loop.model is not None else {}),
            "ent_coef": logged.get("train/ent_coef", ""),
            "gradient_steps": self.model._n_updates,
        }
        self.writer.writerow(row)
        self.fh.flush()
        self.report(row, steps)
        self.rows, self.row_steps, self.last_row = self.rows + 1, steps, row
        self.collect_s = self.learn_s = 0.0
        self.next_row = (steps // self.opts.log_every + 1) * self.opts.log_every
        failing = self.errors.add(row)
        if failing:
            self.outcome["failing"] = failing

    def report(self, row: dict[str, Any], steps: int) -> None:
        """TensorBoard scalars and the progress bar."""
        for key in ("success_rate", "mean_env_return", "mean_feedback", "queries", "teacher_errors",
                    "value_loss", "surrogate_loss", "ent_coef"):  # fmt: skip
            if row[key] != "":
                self.tb.add_scalar(f"Lafite/{key}", row[key], steps)
        if self.bar is not None:
            self.bar.update(steps - self.row_steps)
            sr = row["success_rate"]
            self.bar.set_postfix(success=f"{sr:.0%}" if sr != "" else "-", queries=row["queries"])

    def checkpoint(self, teacher: dict[str, Any] | None = None) -> None:
        """A row for the steps since the last one, ``resume.pt`` (the model, its replay buffer, Lafite's
        state; ``teacher``: the scheduler's state to save instead of its current one), ``model_<env steps>.zip``."""
        self.row()  # what was counted since the last row is written before the state is saved
        model: Any = self.model
        loop, steps = self.loop, model.num_timesteps
        sb3, replay = io.BytesIO(), io.BytesIO()
        model.save(sb3)
        model.save_replay_buffer(replay)
        lafite = {
            "env_steps": steps,
            "vector_steps": self.env.feedback.teacher.steps,
            "rows": self.rows,
            "wall_s": self.wall_before + time.perf_counter() - self.t_start,
            "worker_restarts": self.restarts_before + self.env.venv.restarts,
            "rng": rng_state(),
            "action_rng": model.action_space.np_random.bit_generator.state,
            **teacher_state(loop),
            **(teacher or {}),
            "last_row": self.last_row,
        }
        norm = model.get_vec_normalize_env()
        sync_to_disk(self.fh, loop.log)  # the rows and records resume.pt vouches for are on disk first
        saved = {"sb3": sb3.getvalue(), "replay": replay.getvalue(), "lafite": lafite}
        write_torch(self.out / RESUME_FILE, {**saved, "obs_norm": norm_bytes(norm) if norm is not None else None})
        save_zip(model, self.out / f"model_{steps}.zip", norm)
        self.next_ckpt = (steps // self.opts.checkpoint_every + 1) * self.opts.checkpoint_every
