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


_VALUES: dict[str, tuple[type, float, float | None]] = {
    "num_steps_per_env": (int, 1, None),
    "save_interval": (int, 1, None),
    "algorithm.num_learning_epochs": (int, 1, None),
    "algorithm.num_mini_batches": (int, 1, None),
    "algorithm.clip_param": (float, 0, None),
    "algorithm.gamma": (float, 0, 1),
    "algorithm.lam": (float, 0, 1),
    "algorithm.value_loss_coef": (float, 0, None),
    "algorithm.entropy_coef": (float, 0, None),
    "algorithm.learning_rate": (float, 0, None),
    "algorithm.max_grad_norm": (float, 0, None),
    "algorithm.desired_kl": (float, 0, None),
    "actor.distribution_cfg.init_std": (float, 0, None),
}
"""The numbers of the merged block that rsl-rl reads only once it trains (or fails on obscurely):
their kind and range, checked when the config is read."""


def check_rsl_rl(block: dict[str, Any], path: str = "train.rsl_rl") -> None:
    """A one-line ``ValueError`` naming the key and the value where a number of :data:`_VALUES` in
    the merged ``block`` has the wrong kind or range (other keys are rsl-rl's to judge)."""
    for key, (kind, low, high) in _VALUES.items():
        node: Any = block
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            continue
        number = isinstance(node, (int, float)) and not isinstance(node, bool)
        ok = number and (kind is float or isinstance(node, int)) and node >= low and (high is None or node <= high)
        if not ok:
            what = "an integer" if kind is int else "a number"
            bound = f">= {low}" if high is None else f"in [{low}, {high}]"
            raise ValueError(f"{path}.{key}: expected {what} {bound}, received {node!r}")
    for net in ("actor", "critic"):
        dims = block.get(net, {}).get("hidden_dims") if isinstance(block.get(net), dict) else None
        if dims is not None and (
            not isinstance(dims, list)
            or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 1 for d in dims)
        ):
            raise ValueError(
                f"{path}.{net}.hidden_dims: expected a list of layer sizes (integers >= 1), received {dims!r}"
            )
