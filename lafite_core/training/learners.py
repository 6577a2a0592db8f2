"""Learners: what trains a run's policy (``train.learner``), a plugin kind like teachers and tasks.

Every learner trains through the same feedback loop (the teacher, its schedule, its budget, its
``feedback.jsonl``) and writes the same run directory: ``config.yaml``, ``metrics.csv``,
``feedback.jsonl``, checkpoints, ``resume.pt`` (``--resume``), ``eval.json``, ``curves.png`` and
TensorBoard events. The core registers two (``register_learners``, docs/hooks.md):

- ``ppo`` (the default): rsl-rl's PPO, set by ``train.rsl_rl`` (:mod:`lafite_core.training.train`).
- ``sac``: Stable-Baselines3's SAC, an off-policy learner with a replay buffer, set by
  ``train.options`` (:mod:`lafite_core.training.offpolicy`; ``pip install "lafite[sb3]"``).
- ``tqc`` and ``crossq``: sb3-contrib's TQC and CrossQ, the same way.

Example:
    >>> from lafite_core.plugins import collect_registry, make_plugin_manager
    >>> sorted(collect_registry(make_plugin_manager(load_entrypoints=False)).learners)
    ['crossq', 'ppo', 'sac', 'tqc']
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lafite_core.training.offpolicy import ALGORITHMS

Policy = Callable[[Any], Any]
"""A policy: a ``TensorDict`` with group ``policy`` (observations) to actions (a tensor)."""


def _nothing(cfg: Any) -> None:
    return None


@dataclass(frozen=True)
class Learner:
    """A learner a plugin registers (``register(Learner(...))``)."""

    name: str
    """What ``train.learner`` names."""
    train: Callable[..., Any]
    """``train(setup, out, progress, evaluate_after, resume, on_start) -> RunResult``: the whole run
    into the directory ``out`` (:func:`lafite_core.training.train.train` has set torch to one thread
    and checked ``setup``'s names)."""
    load_policy: Callable[..., tuple[Policy, Path]]
    """``load_policy(cfg, run_dir, task) -> (policy, checkpoint)``: the deterministic policy of the
    run's latest checkpoint (``lafite eval``, ``--video``, ``compare --clips``); ``task`` is the
    run's ``TaskSpec``, its rules applied. A learner that can also sample its policy's actions
    takes ``stochastic=True`` (``lafite eval --stochastic``), drawing them from torch's generator."""
    check: Callable[[Any], None] = _nothing
    """``check(cfg)``: raise :class:`~lafite_core.config.ConfigError` (one line) for settings it
    cannot train with (its options, a missing extra) before any worker starts or file is written."""
    groups: bool = False
    """Whether it steps the envs in ``env.groups`` (only ``ppo``'s rollout does); others refuse ``groups`` > 1."""

    def verify(self, cfg: Any) -> None:
        """:attr:`check`, after refusing an ``env.groups`` this learner does not step in."""
        if cfg.env.groups != 1 and not self.groups:
            from lafite_core.config import ConfigError

            raise ConfigError(
                f"env.groups: {cfg.env.groups} overlaps PPO's rollout; the {self.name} learner steps every env "
                "at once: set env.groups: 1 (or train.learner: ppo)"
            )
        self.check(cfg)


def _ppo_train(setup: Any, out: Path, progress: bool, evaluate_after: bool, resume: bool, on_start: Any) -> Any:
    from lafite_core.training.train import train_ppo

    return train_ppo(setup, out, progress, evaluate_after, resume, on_start)


def _ppo_policy(cfg: Any, run_dir: Path, task: Any, stochastic: bool = False) -> tuple[Policy, Path]:
    from lafite_core.training.saved_runs import ppo_policy

    return ppo_policy(cfg, run_dir, task, stochastic)


def _ppo_check(cfg: Any) -> None:
    from lafite_core.config import ConfigError
    from lafite_core.training.runner import check_rsl_rl

    if cfg.train.options:
        key = next(iter(cfg.train.options))
        raise ConfigError(
            f"train.options.{key}: the ppo learner takes no train.options; its settings are train.rsl_rl "
            "(or choose another train.learner, e.g. sac)"
        )
    check_rsl_rl(cfg)


def _offpolicy_train(setup: Any, out: Path, progress: bool, evaluate_after: bool, resume: bool, on_start: Any) -> Any:
    from lafite_core.training.offpolicy_run import train_offpolicy

    return train_offpolicy(setup, out, progress, evaluate_after, resume, on_start)


def _offpolicy_policy(cfg: Any, run_dir: Path, task: Any, stochastic: bool = False) -> tuple[Policy, Path]:
    from lafite_core.training.offpolicy import load_offpolicy

    return load_offpolicy(cfg, run_dir, stochastic)


def _offpolicy_check(cfg: Any) -> None:
    from lafite_core.training.offpolicy import check_offpolicy

    check_offpolicy(cfg)


PPO = Learner("ppo", _ppo_train, _ppo_policy, _ppo_check, groups=True)
BUILTIN = (
    PPO,
    *(Learner(name, _offpolicy_train, _offpolicy_policy, _offpolicy_check) for name in ALGORITHMS),
)
