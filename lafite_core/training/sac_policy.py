"""Off-policy policies with the reference state for the critics only (``train.options.critic_anchor``).

A verdict judges the motion since the env's reference state, so the reward a transition stored
in the replay buffer earned depends on where that state was and on how many steps ago the last
query came, which the task's observation does not show. With ``critic_anchor: true`` the
learner's observations carry both (:meth:`~lafite_core.feedback.track.EnvTrack.features`, after
the task's entries); the critics read all of it, the actor only the task's part, so the policy
needs no teacher to act (evaluation, videos: the missing entries are zeros it never reads).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import SACPolicy


class TaskPart(BaseFeaturesExtractor):
    """The first ``size`` entries of a flat observation: the task's own."""

    def __init__(self, observation_space: gym.spaces.Box, size: int) -> None:
        super().__init__(observation_space, size)
        self.size = size

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations[..., : self.size]


class TaskPartActor:
    """Mixed in before an SB3 off-policy policy: its actor reads the first ``actor_obs`` entries."""

    actor_obs: int

    def __init__(self, *args: Any, actor_obs: int, **kwargs: Any) -> None:
        if kwargs.get("share_features_extractor"):
            raise ValueError("critic_anchor: the actor and the critics read different inputs; share_features_extractor "
                             "must be false")  # fmt: skip
        self.actor_obs = int(actor_obs)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Any:
        part = TaskPart(self.observation_space, self.actor_obs)  # type: ignore[attr-defined]
        return super().make_actor(part)  # type: ignore[misc]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "actor_obs": self.actor_obs}  # type: ignore[misc]


class CriticAnchorPolicy(TaskPartActor, SACPolicy):
    """SAC's policy, the actor on the task's observation."""
