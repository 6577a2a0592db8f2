"""rsl-rl's PPO with the two hooks Lafite's feedback needs, selected the rsl-rl way.

``train.rsl_rl.algorithm.class_name`` names the algorithm class, as in rsl-rl. Lafite's default is
:class:`LafitePPO` (``lafite_core.training.ppo:LafitePPO``); rsl-rl's plain ``PPO`` in a config means the
same (it is read as ``LafitePPO``, which changes nothing in PPO's maths). Your own algorithm
subclasses :class:`LafitePPO` (or rsl-rl's ``PPO`` and adds these two methods, and for
``feedback.advice: loss`` also :meth:`LafitePPO.store_advice` and :meth:`LafitePPO.advice_update`):

* :meth:`LafitePPO.policy_stats`: per-env value estimate and action log-probability of the last
  :meth:`act`, which the ``uncertainty`` query schedule reads;
* :meth:`LafitePPO.add_credits`: ``feedback.credit: spread`` verdicts added to the rollout's rewards
  before returns are computed.

With ``feedback.advice: loss`` the runner also calls :meth:`LafitePPO.store_advice` every step and
:meth:`LafitePPO.advice_update` after rsl-rl's update: a pass of :func:`advice_loss` over the rollout's
advised states with its own Adam over the actor (rsl-rl's update and its optimizer are unchanged).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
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

    advice: torch.Tensor | None = None
    """The rollout's advice so far, ``[num_steps_per_env, num_envs, 4]`` (``feedback.advice: loss``)."""

    def store_advice(self, dirs: np.ndarray) -> None:
        """The advice each env's action of this step followed (zeros: none), beside the transition
        :meth:`process_env_step` is about to store."""
        if self.advice is None:
            self.advice = torch.zeros((*self.storage.actions.shape[:2], dirs.shape[1]), device=self.device)
        self.advice[self.storage.step] = torch.as_tensor(dirs, device=self.device)

    advice_optimizer: torch.optim.Optimizer | None = None
    """The advice pass's own Adam over the actor, at PPO's current learning rate (made on first use,
    saved in checkpoints). Not PPO's optimizer: PPO's momentum would drive the pass at full step size
    however small its weight, and the pass's would carry into PPO's next update."""

    def advice_update(self, weight: float, step: float) -> float:
        """After :meth:`update`: ``num_learning_epochs`` x ``num_mini_batches`` steps of ``weight *``
        :func:`advice_loss` over the rollout's advised states (the actor's gradient only, clipped as
        PPO's, by :attr:`advice_optimizer`); the mean loss (0 when nothing was advised or ``weight`` is 0)."""
        if self.advice is None:
            return 0.0
        dirs, self.advice = self.advice.flatten(0, 1).clone(), None  # a fresh buffer for the next rollout
        keep = dirs.ne(0).any(-1)
        if weight <= 0 or not bool(keep.any()):
            return 0.0
        obs, acts, dirs = (
            self.storage.observations.flatten(0, 1)[keep],
            self.storage.actions.flatten(0, 1)[keep],
            dirs[keep],
        )
        opt = self._advice_optimizer()
        for group in opt.param_groups:
            group["lr"] = self.learning_rate  # PPO's schedule (adaptive: moved by the KL) applies
        losses = []
        for _ in range(self.num_learning_epochs):
            for idx in torch.randperm(len(dirs), device=self.device).chunk(self.num_mini_batches):
                loss = weight * advice_loss(self.actor(obs[idx]), acts[idx], dirs[idx], step)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
                opt.step()
                losses.append(loss.item())
        opt.zero_grad(set_to_none=True)  # no advice gradient is left on the actor for PPO's next update
        return float(np.mean(losses))

    def _advice_optimizer(self) -> torch.optim.Optimizer:
        if self.advice_optimizer is None:
            self.advice_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.learning_rate)
        return self.advice_optimizer

    def save(self) -> dict:
        """rsl-rl's checkpoint dict, with the advice pass's optimizer once it has one."""
        saved = super().save()
        if self.advice_optimizer is not None:
            saved["advice_optimizer_state_dict"] = self.advice_optimizer.state_dict()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's :meth:`load`, and the advice pass's optimizer where the checkpoint holds one."""
        resumed = super().load(loaded_dict, load_cfg, strict)
        if "advice_optimizer_state_dict" in loaded_dict and (load_cfg is None or load_cfg.get("optimizer")):
            self._advice_optimizer().load_state_dict(loaded_dict["advice_optimizer_state_dict"])
        return resumed


def advice_loss(mean: torch.Tensor, actions: torch.Tensor, dirs: torch.Tensor, step: float) -> torch.Tensor:
    """D-COACH's corrected-action loss: the mean, over the advised axes of the advised states, of
    ``(mean - clip(clip(action, -1, 1) + step * sign, -1, 1))**2``; axes without advice add nothing.

    Example:
        >>> mean = torch.tensor([[0.0, 0.0, 0.5, 0.0]])
        >>> taken = torch.tensor([[0.1, 0.3, 0.5, 2.0]])  # the env clips actions to [-1, 1]
        >>> advice = torch.tensor([[1.0, 0.0, -1.0, 1.0]])  # +x, y as it is, down, close
        >>> round(advice_loss(mean, taken, advice, 0.2).item(), 4)  # (0.3**2 + 0.2**2 + 1.0**2) / 3
        0.3767
    """
    axes = dirs.shape[-1]
    target = (actions[..., :axes].clamp(-1.0, 1.0) + step * dirs).clamp(-1.0, 1.0)
    advised = dirs.ne(0)
    return ((mean[..., :axes] - target) ** 2 * advised).sum() / advised.sum().clamp(min=1)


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
