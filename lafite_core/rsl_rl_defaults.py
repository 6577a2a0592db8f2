"""The ``train.rsl_rl`` block: Lafite's PPO defaults for rsl-rl-lib 5.x and how a config's own
block merges over them (a saved config parses without importing torch or rsl-rl).

Example:
    >>> merge_rsl_rl({"algorithm": {"class_name": "PPO", "entropy_coef": 0.01}})["algorithm"]["class_name"]
    'lafite_core.training.ppo:LafitePPO'
"""

from __future__ import annotations

import copy
from typing import Any


def default_rsl_rl() -> dict[str, Any]:
    """Lafite's PPO defaults for rsl-rl-lib 5.x (any key can be overridden in ``train.rsl_rl``)."""
    return {
        "num_steps_per_env": 32,
        "save_interval": 50,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [256, 256],
            "activation": "elu",
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [256, 256], "activation": "elu", "obs_normalization": True},
        "algorithm": {
            # rsl-rl's PPO plus Lafite's two hooks (lafite_core/training/ppo.py); "PPO" is read as this
            "class_name": "lafite_core.training.ppo:LafitePPO",
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "value_loss_coef": 1.0,
            "entropy_coef": 0.005,
            "learning_rate": 3.0e-4,
            "max_grad_norm": 1.0,
            "schedule": "fixed",
            "desired_kl": 0.01,
        },
        "logger": "tensorboard",
    }


LAFITE_PPO = "lafite_core.training.ppo:LafitePPO"
"""``algorithm.class_name`` of Lafite's PPO subclass (:class:`lafite_core.training.ppo.LafitePPO`)."""
PLAIN_PPO_NAMES = (
    "PPO",
    "rsl_rl.algorithms:PPO",
    "rsl_rl.algorithms.PPO",
    "rsl_rl.algorithms.ppo:PPO",
    "lafite_core.ppo:LafitePPO",  # where LafitePPO was before lafite_core/training/ (archived runs)
)
"""rsl-rl's own PPO as a config may name it, and this class's earlier path: read as :data:`LAFITE_PPO`."""


def _lafite_ppo(rsl_rl: dict[str, Any]) -> dict[str, Any]:
    """``algorithm.class_name: PPO`` (rsl-rl's own, as older configs say) read as Lafite's PPO subclass."""
    alg = rsl_rl.get("algorithm")
    if isinstance(alg, dict) and alg.get("class_name") in PLAIN_PPO_NAMES:
        return {**rsl_rl, "algorithm": {**alg, "class_name": LAFITE_PPO}}
    return rsl_rl


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        old = out.get(k)
        # merge into the default block unless the override names another class (then it replaces it)
        if (
            isinstance(v, dict)
            and isinstance(old, dict)
            and v.get("class_name", old.get("class_name")) == old.get("class_name")
        ):
            out[k] = deep_merge(old, v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def merge_rsl_rl(block: dict[str, Any]) -> dict[str, Any]:
    """A config's ``train.rsl_rl`` over :func:`default_rsl_rl` (rsl-rl's plain PPO read as Lafite's)."""
    return deep_merge(default_rsl_rl(), _lafite_ppo(block))
