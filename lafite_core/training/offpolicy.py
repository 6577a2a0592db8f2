"""The off-policy learners (``train.learner: sac``, ``tqc``, ``crossq``): Stable-Baselines3's SAC
and sb3-contrib's TQC and CrossQ (:data:`ALGORITHMS`) through Lafite's feedback loop.

The envs step in :class:`~lafite_core.envs.vector_env.PandaVectorEnv`'s workers; the teacher, its
schedule, its budget and its ``feedback.jsonl`` live in this process
(:class:`~lafite_core.sb3.LafiteVecEnv`), as with PPO. Every transition goes into the replay
buffer with the reward ``r_env + weight * score``. Needs ``pip install "lafite[sb3]"``.

Settings (``train.options``): the algorithm's own arguments (``learning_rate``, ``buffer_size``,
``learning_starts``, ``batch_size``, ``tau``, ``gamma``, ``train_freq``, ``gradient_steps``,
``ent_coef``, ``target_entropy``, ``policy_kwargs`` ...) over its defaults (:data:`SAC_DEFAULTS`,
:data:`CROSSQ_DEFAULTS`), and Lafite's :class:`OffPolicyOptions` (``log_every``,
``checkpoint_every``, ``obs_normalization``, ``critic_anchor``). ``train_freq`` counts vector
steps (all envs step once), so the gradient steps per env step are ``gradient_steps / (train_freq
* env.num_envs)``.

The run directory is a PPO run's: ``metrics.csv`` (a row per ``log_every`` env steps; ``value_loss``
is the critic's loss, ``surrogate_loss`` the actor's, and ``ent_coef`` and ``gradient_steps`` are
added), ``feedback.jsonl``, ``resume.pt`` (the model, its replay buffer and Lafite's state, every
``checkpoint_every`` env steps and on SIGINT / SIGTERM or a person's quit), ``model_<env
steps>.zip`` (Stable-Baselines3's format: ``SAC.load``, ``TQC.load`` ...), TensorBoard events,
``eval.json`` and ``curves.png``. After a kill, ``--resume`` continues from ``resume.pt`` and says
how many env steps it does again.
"""

from __future__ import annotations

import copy
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lafite_core.config import Config, ConfigError
from lafite_core.options import option, parse_options

SAC_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "buffer_size": None,
    "learning_starts": 5_000,
    "batch_size": 256,
    "tau": 0.005,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 4,
    "policy_kwargs": {"net_arch": [256, 256]},
}
"""Lafite's SAC settings, under ``train.options`` (``buffer_size: null``: the run's ``total_steps``,
at most 1,000,000: every transition is kept)."""

_NUMBERS: dict[str, tuple[type | tuple[type, ...], float]] = {
    "learning_rate": ((int, float), 0),
    "buffer_size": (int, 1),
    "learning_starts": (int, 0),
    "batch_size": (int, 1),
    "tau": ((int, float), 0),
    "gamma": ((int, float), 0),
    "gradient_steps": (int, 1),
}

CROSSQ_DEFAULTS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "buffer_size": None,
    "learning_starts": 5_000,
    "batch_size": 256,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 4,
}
"""Lafite's CrossQ settings: SAC's where CrossQ takes them, its paper's learning rate, and
sb3-contrib's own networks (no target networks; batch renormalisation in the critics)."""


@dataclass(frozen=True)
class Algorithm:
    """An off-policy algorithm of the Stable-Baselines3 family that a learner trains with."""

    name: str
    """``train.learner``."""
    module: str
    cls: str
    package: str
    """What ``pip`` installs for it (in ``lafite[sb3]``)."""
    defaults: dict[str, Any]

    @property
    def title(self) -> str:
        """How messages name it: ``Stable-Baselines3's SAC``."""
        return f"{'Stable-Baselines3' if self.package == 'stable-baselines3' else self.package}'s {self.cls}"


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm("sac", "stable_baselines3", "SAC", "stable-baselines3", SAC_DEFAULTS),
        Algorithm("tqc", "sb3_contrib", "TQC", "sb3-contrib", SAC_DEFAULTS),
        Algorithm("crossq", "sb3_contrib", "CrossQ", "sb3-contrib", CROSSQ_DEFAULTS),
    )
}
"""The off-policy learners: Stable-Baselines3's SAC, sb3-contrib's TQC (truncated quantile critics)
and CrossQ (no target networks, batch renormalisation)."""


def algorithm_class(learner: str) -> Any:
    """The SB3 class ``train.learner`` names (one line naming the extra when it is not installed)."""
    import importlib

    algo = ALGORITHMS[learner]
    try:
        return getattr(importlib.import_module(algo.module), algo.cls)
    except ImportError:
        raise ConfigError(f'train.learner: {learner} needs {algo.package}: pip install "lafite[sb3]"') from None


EXTRA_FIELDS = ["ent_coef", "gradient_steps"]
"""``metrics.csv`` columns after PPO's: SAC's entropy coefficient and its gradient steps so far."""

_NOT_OPTIONS = ("self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model")


@dataclass(frozen=True)
class OffPolicyOptions:
    log_every: int = option(4_096, ge=1)
    """Env steps per ``metrics.csv`` row."""
    checkpoint_every: int = option(20_480, ge=1)
    """Env steps between checkpoints (``resume.pt`` with the replay buffer, and ``model_<env steps>.zip``)."""
    obs_normalization: bool = True
    """Observations scaled by their running mean and std (SB3's ``VecNormalize``; the replay buffer
    keeps them raw), as the ppo learner's ``obs_normalization``; the statistics are saved beside each
    ``model_<env steps>.zip`` as ``model_<env steps>.obs_norm.pkl``."""
    critic_anchor: bool = False
    """The critics also see each env's motion since its reference state and the steps since it and
    since the last query (what the next verdict depends on; :mod:`lafite_core.training.sac_policy`);
    the actor sees the task's observation only, as at evaluation."""


LAFITE_KEYS = ("log_every", "checkpoint_every", "obs_normalization", "critic_anchor")


def with_defaults(learner: str, options: dict[str, Any]) -> dict[str, Any]:
    """``train.options`` of an off-policy ``learner`` over its defaults and Lafite's
    :class:`OffPolicyOptions` (the ppo learner's, and a plugin learner's, as they are).

    Example:
        >>> with_defaults("sac", {"batch_size": 128})["batch_size"], with_defaults("sac", {})["critic_anchor"]
        (128, False)
    """
    if learner not in ALGORITHMS:
        return options
    from dataclasses import asdict

    return {**asdict(OffPolicyOptions()), **copy.deepcopy(ALGORITHMS[learner].defaults), **options}


def offpolicy_settings(cfg: Config) -> tuple[OffPolicyOptions, dict[str, Any]]:
    """Lafite's options and the algorithm's keyword arguments from ``train.options`` (over its
    :class:`Algorithm` defaults), checked against its signature (one line naming an option it does
    not take)."""
    learner = cfg.train.learner
    given = cfg.train.options
    valid = [p for p in inspect.signature(algorithm_class(learner).__init__).parameters if p not in _NOT_OPTIONS]
    unknown = [k for k in given if k not in valid and k not in LAFITE_KEYS]
    if unknown:
        raise ConfigError(
            f"train.options.{unknown[0]}: not an option of the {learner} learner; valid options are "
            f"{sorted([*valid, *LAFITE_KEYS])}"
        )
    try:
        opts = parse_options(OffPolicyOptions, {k: v for k, v in given.items() if k in LAFITE_KEYS}, "train.options")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    # a copy: SB3 writes into what it is given (policy_kwargs gains use_sde), and the config must not change
    defaults = ALGORITHMS[learner].defaults
    kwargs = copy.deepcopy({**defaults, **{k: v for k, v in given.items() if k not in LAFITE_KEYS}})
    for key, (kind, low) in _NUMBERS.items():  # SB3 reads some only when it trains: check them now
        if key not in kwargs:
            continue
        value: Any = kwargs[key]
        if key == "buffer_size" and value is None:
            continue
        ok = isinstance(value, kind) and not isinstance(value, bool) and value >= low  # type: ignore[operator]
        if not ok and not (key == "gradient_steps" and value == -1):
            what = "an integer" if kind is int else "a number"
            raise ConfigError(f"train.options.{key}: expected {what} >= {low}, received {value!r}")
    if kwargs["buffer_size"] is None:
        kwargs["buffer_size"] = min(cfg.train.total_steps, 1_000_000)
    return opts, kwargs


def check_offpolicy(cfg: Config) -> None:
    """Before any worker starts: the library installed, no reward rewriting, and the algorithm built
    with the settings on a tiny in-memory env (its complaints become one :class:`ConfigError` line)."""
    learner = cfg.train.learner
    algo = algorithm_class(learner)
    from lafite_core.wrappers import refuse_stored_rewards

    refuse_stored_rewards(cfg.feedback.asynchronous, cfg.feedback.credit, f"the {learner} learner", cfg.feedback.advice)
    import gymnasium as gym

    opts, kwargs = offpolicy_settings(cfg)
    if opts.critic_anchor and (kwargs.get("policy_kwargs") or {}).get("share_features_extractor"):
        raise ConfigError(
            "train.options.critic_anchor: the actor and the critics read different inputs; set "
            "train.options.policy_kwargs.share_features_extractor: false (or critic_anchor: false)"
        )
    if cfg.feedback.schedule.get("name") == "uncertainty":
        raise ConfigError(
            f"feedback.schedule.name: uncertainty reads PPO's value estimates, which the {learner} learner "
            "does not give; choose every_k, budget or phase_change, or train.learner: ppo"
        )
    freq = kwargs["train_freq"]
    if (
        isinstance(freq, (list, tuple))
        and len(freq) == 2
        and str(freq[1]).startswith("episode")
        and cfg.env.num_envs > 1
    ):
        raise ConfigError(
            f"train.options.train_freq: {list(freq)} counts episodes, which Stable-Baselines3 allows with one env "
            f"only (env.num_envs is {cfg.env.num_envs}); count steps instead, e.g. train_freq: 1"
        )
    if kwargs.get("optimize_memory_usage"):
        raise ConfigError(
            "train.options.optimize_memory_usage: true keeps no next observations, and a resumed run's last "
            "stored transition would be wrong; leave it false"
        )

    class SettingsProbe(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (8,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    probe = {**kwargs, "buffer_size": 16}
    try:
        algo("MlpPolicy", SettingsProbe(), device=cfg.train.device, **probe)
    except (TypeError, ValueError, KeyError, AssertionError, AttributeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(
            f"train.options: {ALGORITHMS[learner].title} rejected the settings: {type(exc).__name__}: {first}"
        ) from None


def policy_of(model: Any, norm: Any = None, stochastic: bool = False) -> Any:
    """``model``'s deterministic actions (``stochastic``: sampled) as the evaluation and the videos
    call a policy; ``norm``: its ``VecNormalize`` (observations scaled by the statistics it has, not updated)."""
    import torch

    size = model.observation_space.shape[0]

    def act(td: Any) -> Any:
        obs = td["policy"].cpu().numpy()
        if obs.shape[-1] < size:  # critic_anchor: the critics' entries, which the actor never reads
            obs = np.concatenate([obs, np.zeros((*obs.shape[:-1], size - obs.shape[-1]), obs.dtype)], -1)
        obs = norm.normalize_obs(obs) if norm is not None else obs
        actions, _ = model.predict(obs, deterministic=not stochastic)
        return torch.as_tensor(actions)

    return act


def load_offpolicy(cfg: Config, run: Path, stochastic: bool = False) -> tuple[Any, Path]:
    """The policy of the run's latest ``model_<env steps>.zip`` (with its ``.obs_norm.pkl``, if
    written); ``stochastic``: its actions sampled."""
    algo = algorithm_class(cfg.train.learner)
    import pickle

    from lafite_core.training.saved_runs import latest_checkpoint

    ckpt = latest_checkpoint(run, (".zip",))
    if ckpt is None:
        raise ConfigError(
            f"{run}: no checkpoint model_<env steps>.zip found (an off-policy run writes one per checkpoint)"
        )
    stats = ckpt.with_suffix(".obs_norm.pkl")
    norm = pickle.loads(stats.read_bytes()) if stats.is_file() else None
    return policy_of(algo.load(ckpt, device=cfg.train.device), norm, stochastic), ckpt


def save_zip(model: Any, path: Path, norm: Any = None) -> None:
    """``model`` to ``path`` (SB3's zip) and ``norm``'s statistics beside it, each through a rename."""
    if norm is not None:
        write_bytes(path.with_suffix(".obs_norm.pkl"), norm_bytes(norm))
    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(tmp)
    tmp.replace(path)


def norm_bytes(norm: Any) -> bytes:
    """A ``VecNormalize``'s statistics, pickled without its env (SB3's own ``save`` format)."""
    import pickle

    return pickle.dumps(norm)


def write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def grow_replay(model: Any, size: int) -> None:
    """``model``'s replay buffer made to hold ``size`` transitions where it holds fewer, every one
    it holds kept in order: a run extended with ``--resume`` (a longer ``train.total_steps``,
    ``buffer_size`` not set) gets the buffer a fresh run of its new length has. A buffer is never
    shrunk (a shorter ``total_steps`` keeps it whole), and one that cannot be copied (another
    buffer class, ``optimize_memory_usage``) is kept as it is, with a line saying so."""
    from stable_baselines3.common.buffers import ReplayBuffer

    old = model.replay_buffer
    if max(size // old.n_envs, 1) <= old.buffer_size:
        return
    if type(old) is not ReplayBuffer or old.optimize_memory_usage:
        print(
            f"lafite: the replay buffer ({type(old).__name__}) keeps its {old.buffer_size * old.n_envs} transitions "
            f"(it cannot be grown to {size}): the oldest go first as before",
            file=sys.stderr,
        )
        return
    new = ReplayBuffer(
        size,
        old.observation_space,
        old.action_space,
        device=old.device,
        n_envs=old.n_envs,
        handle_timeout_termination=old.handle_timeout_termination,
    )
    held = np.r_[old.pos : old.buffer_size, : old.pos] if old.full else np.arange(old.pos)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        getattr(new, name)[: len(held)] = getattr(old, name)[held]
    new.pos, new.full = len(held), False
    model.replay_buffer, model.buffer_size = new, size
