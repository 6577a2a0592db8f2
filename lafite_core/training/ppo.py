"""rsl-rl's PPO with the two hooks Lafite's feedback needs, selected the rsl-rl way.

``train.rsl_rl.algorithm.class_name`` names the algorithm class, as in rsl-rl. Lafite's default is
:class:`LafitePPO` (``lafite_core.training.ppo:LafitePPO``); rsl-rl's plain ``PPO`` in a config means the
same (it is read as ``LafitePPO``, which changes nothing in PPO's maths). Your own algorithm
subclasses :class:`LafitePPO` (or rsl-rl's ``PPO`` and adds these two methods):

* :meth:`LafitePPO.policy_stats`: per-env value estimate and action log-probability of the last
  :meth:`act`, which the ``uncertainty`` query schedule reads;
* :meth:`LafitePPO.add_credits`: ``feedback.credit: spread`` verdicts added to the rollout's rewards
  before returns are computed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rsl_rl.algorithms import PPO


class LafitePPO(PPO):
    """rsl-rl's PPO; :meth:`act`, :meth:`update` and the losses are rsl-rl's own."""

    def policy_stats(self) -> dict[str, np.ndarray]:
        """Per env, the critic's value and the action's log-probability at the last :meth:`act`."""
        t = self.transition
        return {
            "value": t.values.view(-1).cpu().numpy(),  # type: ignore[union-attr]
            "log_prob": t.actions_log_prob.view(-1).cpu().numpy(),  # type: ignore[union-attr]
        }

    def add_credits(self, credits: list[tuple[int, int, int, float]], rollout_start: int) -> None:
        """Add spread verdicts to the stored rollout's rewards (see :func:`apply_credits`)."""
        apply_credits(self.storage.rewards, credits, rollout_start)


def apply_credits(rewards: Any, credits: list[tuple[int, int, int, float]], rollout_start: int) -> None:
    """Add spread verdicts to a rollout's rewards (``[steps, envs, 1]``), evenly over their steps.

    Each credit is ``(env, first_step, last_step, total)`` in vector steps; shares of steps before
    this rollout (already trained on) go to its first step.

    Example:
        >>> r = np.zeros((4, 1, 1))
        >>> apply_credits(r, [(0, 1, 4, 2.0)], rollout_start=2)
        >>> r[:, 0, 0].tolist()
        [1.0, 0.5, 0.5, 0.0]
    """
    for env, first, last, total in credits:
        share = total / (last - first + 1)
        for step in range(first, last + 1):
            rewards[max(step - rollout_start, 0), env, 0] += share
