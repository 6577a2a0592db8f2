"""``env.groups``: PPO's rollout with the learner's work overlapped with the env workers' stepping.

With ``groups: 1`` (the default) a vector step is: the policy acts for every env, the workers step,
and the learner (feedback loop, rsl-rl storage and logging) works while they wait. With ``groups:
G`` the workers are split into ``G`` groups (``PandaVectorEnv.worker_groups``) and their steps are
staggered: the learner waits only for group ``g``'s step, acts for its envs and sends them their
next actions while the other groups still step, and the feedback loop, storage and logging of a
step run while every group steps the next one (EnvPool's and Sample Factory's double buffering).

What is computed is the same as ``groups: 1``: every env's action comes from the policy of this
rollout and its own observation, each step's feedback loop sees every env at once, and rsl-rl
stores the same transitions. Only the policy is called per group; where a group's rows give what
the whole batch gives (float32 GEMM is row-invariant on CPU in practice, and the Gaussian
sampler draws the same numbers for any split into multiples of 16 values: 4 envs of 4 actions),
the run is bit-identical to ``groups: 1`` (``tests/training/test_grouped.py``). ``groups`` is
recorded in the run's config either way, so archives never mix the two.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from lafite_core.training.runner import LafiteRunner


def grouped_rollout(runner: LafiteRunner, obs: Any, groups: list[list[int]]) -> Any:
    """``num_steps_per_env`` steps of every env with the workers in ``groups``; the last observations."""
    alg, env = runner.alg, runner.env
    envs = [env.venv.group_envs(g) for g in groups]  # type: ignore[attr-defined]
    rows = [slice(idx[0], idx[-1] + 1) for idx in envs]  # a group's envs are consecutive
    pending: tuple[torch.Tensor, dict[str, Any]] | None = None  # the step in flight: actions, transition
    steps = runner.cfg["num_steps_per_env"]
    try:
        for k in range(steps + 1):
            actions = torch.zeros((env.num_envs, env.num_actions), device=runner.device)
            parts = []
            for workers, rows_g in zip(groups, rows):
                obs_g = obs[rows_g] if pending is None else env.receive(workers).to(runner.device)  # type: ignore[attr-defined]
                if k == steps:
                    continue
                actions[rows_g] = alg.act(obs_g)
                parts.append(dict(vars(alg.transition)))  # every field act() set (a subclass's too)
                env.send(actions, workers)  # type: ignore[attr-defined]
            if pending is not None:  # every group's previous step is in: its feedback and storage
                vars(alg.transition).update(pending[1])
                env.policy_stats = alg.policy_stats()  # type: ignore[attr-defined]
                obs = runner.record_step(*env.finish(pending[0]))  # type: ignore[attr-defined]
            pending = (actions, {f: _joined([p[f] for p in parts]) for f in parts[0]}) if k < steps else None
    except BaseException:  # a quit, a signal, a teacher's failure: no worker keeps an unread step
        with contextlib.suppress(Exception):
            env.venv.drain()  # type: ignore[attr-defined]
        raise
    return obs


def _joined(values: list[Any]) -> Any:
    """One transition field of the groups as one over every env (in env order): tensors and
    ``TensorDict``s concatenated, tuples field by field, ``None`` (unset) kept."""
    if all(v is None for v in values):
        return None
    if isinstance(values[0], tuple):
        return tuple(_joined(list(vs)) for vs in zip(*values))
    return torch.cat(values)


def check_groups(cfg: Any, alg: Any) -> None:
    """Raise a one-line ``ConfigError`` for an ``env.groups`` the run cannot step with."""
    from lafite_core.config import ConfigError
    from lafite_core.envs.vector_env import resolve_workers

    groups = cfg.env.groups
    if groups == 1:
        return
    workers = resolve_workers(cfg.env.workers, cfg.env.num_envs)
    if groups > workers:
        uncapped = resolve_workers(cfg.env.workers, groups)  # what env.workers gives before num_envs caps it
        how = f"'auto': one per core, {uncapped} here" if cfg.env.workers == "auto" else f"{cfg.env.workers!r}"
        caps = [f"env.workers ({how})"] * (uncapped < groups) + [f"env.num_envs ({cfg.env.num_envs})"] * (
            cfg.env.num_envs < groups
        )  # never more workers than envs
        raise ConfigError(
            f"env.groups: {groups} groups need at least as many env workers; env.workers resolves to {workers} "
            f"here: raise {' and '.join(caps)} to at least {groups}, or lower env.groups"
        )
    if alg.actor.is_recurrent or alg.critic.is_recurrent:
        raise ConfigError(
            f"env.groups: {groups} takes feed-forward networks (a recurrent state is kept for every env at "
            f"once); train.rsl_rl's actor or critic is recurrent: use MLPModel networks, or env.groups: 1"
        )
