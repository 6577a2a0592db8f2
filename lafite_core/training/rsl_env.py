"""The rsl-rl ``VecEnv`` adapter: vector env + feedback loop, as rsl-rl's PPO expects them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from lafite_core.envs.vector_env import PandaVectorEnv, StepResult
from lafite_core.feedback.loop import FeedbackLoop


@dataclass
class EpisodeStats:
    """Episodes that ended since the last :meth:`LafiteRslEnv.pop_episodes`."""

    success: list[bool] = field(default_factory=list)
    env_return: list[float] = field(default_factory=list)
    feedback: list[float] = field(default_factory=list)
    length: list[int] = field(default_factory=list)


class LafiteRslEnv(VecEnv):
    """rsl-rl's view of Lafite: observations in a ``TensorDict`` (group ``policy``), shaped rewards.

    ``extras["time_outs"]`` marks truncations at the horizon (PPO bootstraps them);
    success terminates an episode.
    """

    def __init__(self, venv: PandaVectorEnv, loop: FeedbackLoop, horizon: int, seed: int, device: str = "cpu") -> None:
        self.venv = venv
        self.loop = loop
        self.num_envs = venv.num_envs
        self.num_actions = venv.num_actions
        self.max_episode_length = horizon
        self.device = device
        self.cfg: dict = {"horizon": horizon}
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=device)
        obs, infos = venv.reset(seed=seed)
        loop.start(list(infos["scene"]), venv.frames)
        self._obs = torch.as_tensor(obs, device=device)
        self.steps = 0
        self._env_return = np.zeros(self.num_envs)
        self._fb_return = np.zeros(self.num_envs)
        self.episodes = EpisodeStats()
        self.policy_stats: dict[str, np.ndarray] = {}
        """Per-env statistics of the policy for the next step (set by the training loop)."""

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        act = _actions(actions)
        return self._finish(act, self.venv.step(act))  # any Gymnasium vector env with same-step autoreset

    # -- a step in parts (``env.groups``, a PandaVectorEnv: the runner acts for one group while the others step)
    def send(self, actions: torch.Tensor, workers: list[int]) -> None:
        """Start ``workers``' step: their envs' rows of ``actions`` (every env's row) go to them."""
        self.venv.send(_actions(actions), workers)

    def receive(self, workers: list[int]) -> TensorDict:
        """The observations after the step of ``workers``' envs (waiting for them)."""
        obs = torch.as_tensor(self.venv.receive(workers), device=self.device)
        return TensorDict({"policy": obs}, batch_size=[len(obs)], device=self.device)

    def finish(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """The step every worker was sent (with these ``actions``), as :meth:`step` returns it."""
        return self._finish(_actions(actions), self.venv.gather())

    def _finish(self, act: np.ndarray, stepped: tuple) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        res = StepResult.from_infos(*stepped)
        done = res.terminated | res.truncated
        rewards = self.loop.process(
            self.steps,
            act,
            res.rewards,
            res.scenes,
            done,
            res.reset_scenes,
            res.crashed,
            self.policy_stats,
            frames=res.frames,
            reset_frames=res.reset_frames,
        )
        self.steps += 1
        self._env_return += res.rewards
        self._fb_return += self.loop.last_feedback
        self.episode_length_buf += 1
        for i in np.flatnonzero(done):
            self.episodes.success.append(bool(res.terminated[i]))
            self.episodes.env_return.append(float(self._env_return[i]))
            self.episodes.feedback.append(float(self._fb_return[i]))
            self.episodes.length.append(int(self.episode_length_buf[i]))
            self._env_return[i] = 0.0
            self._fb_return[i] = 0.0
            self.episode_length_buf[i] = 0
        self._obs = torch.as_tensor(res.obs, device=self.device)
        extras = {
            "time_outs": torch.as_tensor(res.truncated, device=self.device),
            "log": {"/lafite/feedback_per_step": float(np.mean(self.loop.last_feedback))},
        }
        return (
            self.get_observations(),
            torch.as_tensor(rewards, device=self.device),
            torch.as_tensor(done, device=self.device),
            extras,
        )

    def pop_episodes(self) -> EpisodeStats:
        eps, self.episodes = self.episodes, EpisodeStats()
        return eps

    def close(self) -> None:
        self.venv.close()


def _actions(actions: torch.Tensor) -> np.ndarray:
    """The actions the envs get: clipped to the action space's [-1, 1]."""
    return actions.detach().clamp(-1.0, 1.0).cpu().numpy()
