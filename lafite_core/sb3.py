"""Stable-Baselines3 on a Lafite task with teacher feedback: an SB3 ``VecEnv`` over ``PandaVectorEnv``.

The envs step in ``PandaVectorEnv``'s worker processes; the feedback loop (the teacher, its
budget, its ``feedback.jsonl``) runs in the training process, where a person's terminal or page
lives (SB3's own ``SubprocVecEnv`` would put a teacher in every subprocess). Needs
``pip install "lafite[sb3]"``.

Example:
    >>> from stable_baselines3 import SAC                                       # doctest: +SKIP
    >>> from stable_baselines3.common.vec_env import VecMonitor                  # doctest: +SKIP
    >>> from lafite_core.envs.vector_env import PandaVectorEnv                   # doctest: +SKIP
    >>> venv = PandaVectorEnv({"task": "lift"}, num_envs=4, workers=2)           # doctest: +SKIP
    >>> env = VecMonitor(LafiteVecEnv(venv, source="rule_oracle", out="runs/sac"))  # doctest: +SKIP
    >>> SAC("MlpPolicy", env).learn(200_000)                                     # doctest: +SKIP

Each step's ``infos[i]["lafite"]`` is :mod:`lafite_core.wrappers`' per-env dict; an ended episode
has SB3's ``terminal_observation``, ``TimeLimit.truncated`` and ``is_success``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from lafite_core.feedback.sources import MissingExtra, StopTraining, run_stopping
from lafite_core.wrappers import FeedbackVectorWrapper

try:
    from stable_baselines3.common.vec_env import VecEnv

    _MISSING: MissingExtra | None = None
except ImportError:  # the module imports without it; building the env says what to install
    VecEnv = object  # type: ignore[assignment,misc]
    _MISSING = MissingExtra("LafiteVecEnv", "stable-baselines3", "sb3")

__all__ = ["LafiteVecEnv"]


class LafiteVecEnv(VecEnv):
    """SB3's view of a ``PandaVectorEnv`` (or any same-step Gymnasium vector env of Lafite tasks)
    with teacher feedback in its rewards; the keyword arguments are
    :class:`~lafite_core.wrappers.FeedbackVectorWrapper`'s (``source``, ``options``, ``schedule``,
    ``weight``, ``total_steps``, ``out`` ...)."""

    def __init__(self, venv: Any, **feedback: Any) -> None:
        if _MISSING is not None:
            raise _MISSING
        mode = getattr(venv, "metadata", {}).get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:  # SB3 stores every step as a transition: no reset-only step
            raise ValueError(
                f"LafiteVecEnv: expected a vector env with same-step autoreset; received autoreset_mode {mode!r}: "
                "use lafite_core.envs.vector_env.PandaVectorEnv, or a Gymnasium vector env made with "
                "autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP"
            )
        self.venv = venv
        self.feedback = FeedbackVectorWrapper(venv, **feedback)
        self._actions: np.ndarray | None = None
        # the wrapper's observations: the task's, and with observe_anchor=True the anchor's after them
        super().__init__(venv.num_envs, self.feedback.single_observation_space, venv.single_action_space)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]  # env i gets seed + i (PandaVectorEnv seeds them so)
        obs, _ = self.feedback.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        if run_stopping():  # lafite train was told to stop: not one more step (a person's questions would end neutral)
            raise StopTraining("the run was told to stop")
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        if self._actions is None:
            raise RuntimeError("LafiteVecEnv.step_wait: call step_async(actions) first")
        obs, rewards, terminated, truncated, infos = self.feedback.step(self._actions)
        self._actions = None
        dones = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        lafite = infos["lafite"]
        out: list[dict] = []
        for i in range(self.num_envs):
            info: dict[str, Any] = {"lafite": {k: v if isinstance(v, str) else v[i].item() for k, v in lafite.items()}}
            if dones[i]:
                info["terminal_observation"] = infos["final_obs"][i]
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                info["is_success"] = bool(terminated[i])  # success ends a Lafite episode
            out.append(info)
        return obs, np.asarray(rewards, dtype=np.float32), dones, out

    def close(self) -> None:
        self.feedback.close()

    def _indices(self, indices: None | int | Iterable[int]) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: None | int | Iterable[int] = None) -> list[Any]:
        """The vector env's attribute, once per env (``render_mode`` and the like are shared)."""
        return [getattr(self.venv, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: None | int | Iterable[int] = None) -> None:
        raise AttributeError(
            f"LafiteVecEnv.set_attr({attr_name!r}): the envs live in worker processes; "
            "set it in PandaVectorEnv's env_kwargs instead"
        )

    def env_method(
        self, method_name: str, *method_args: Any, indices: None | int | Iterable[int] = None, **method_kwargs: Any
    ) -> list[Any]:
        raise AttributeError(
            f"LafiteVecEnv.env_method({method_name!r}): the envs live in worker processes and take no calls"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: None | int | Iterable[int] = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
