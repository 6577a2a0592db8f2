"""Teacher feedback for any RL library: Gymnasium wrappers around a Lafite task's env.

:class:`FeedbackWrapper` wraps one ``gymnasium.Env`` made from a Lafite task (a single-env loop),
:class:`FeedbackVectorWrapper` a Gymnasium ``VectorEnv`` of them (``PandaVectorEnv`` included).
Both run the same :class:`~lafite_core.feedback.loop.FeedbackLoop` that ``lafite train`` runs,
in the calling process: one teacher, one budget, one ``feedback.jsonl``. ``step`` returns the
task's reward plus ``weight *`` the teacher's score (the feedback model's where one is set and
the teacher was not asked), and ``info["lafite"]``:

``score``        the verdict used at this step (-1, 0, +1; 0 where no query)
``feedback``     the part of the reward that is the teacher's: ``weight * score`` (plus the
                 advice term, with ``feedback.advice: reward``)
``task_reward``  the env's own reward
``queried``      whether this step was a query (the teacher's or the model's)
``source``       the teacher's name

Example (a plain Gymnasium loop):
    >>> import gymnasium as gym
    >>> env = FeedbackWrapper(gym.make("lafite/PandaLift-v0"), source="rule_oracle")  # doctest: +SKIP
    >>> obs, info = env.reset(seed=0)                                                  # doctest: +SKIP
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())  # doctest: +SKIP
    >>> info["lafite"]["task_reward"] + info["lafite"]["feedback"] == reward             # doctest: +SKIP
    True
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from lafite_core.config import ConfigError, config_from_dict
from lafite_core.envs.tasks import TaskSpec
from lafite_core.envs.vector_infos import StepResult
from lafite_core.feedback.jsonl import FeedbackLog
from lafite_core.feedback.loop import FeedbackLoop
from lafite_core.feedback.track import anchor_size, probe_query
from lafite_core.training.run_setup import make_model, make_scheduler, make_source, resolve

__all__ = ["FeedbackVectorWrapper", "FeedbackWrapper", "Teacher"]

PolicyStats = Callable[[], dict[str, np.ndarray]]
"""Per env, the policy's ``value`` and ``log_prob`` at the action about to be stepped (the
``uncertainty`` schedule reads them)."""


class Teacher:
    """A teacher, its schedule, its feedback model and the feedback loop over ``num_envs`` envs,
    built from the same ``feedback`` keys a config file takes (and checked the same way).

    A learner that builds these parts itself (``train.learner: sac``) hands them over with
    :meth:`from_parts`; it then closes them itself.
    """

    def __init__(
        self,
        task: TaskSpec,
        num_envs: int,
        feedback: dict[str, Any],
        total_steps: int = 0,
        seed: int = 0,
        out: str | Path | None = None,
    ) -> None:
        refuse_stored_rewards(
            feedback.get("asynchronous", False),
            feedback.get("credit", "queried_step"),
            advice=feedback.get("advice", "off"),
        )
        cfg = config_from_dict(
            {
                "task": task.name,
                "env": {"num_envs": num_envs},
                "feedback": {k: v for k, v in feedback.items() if v is not None},
                "train": {"seed": seed, "total_steps": max(int(total_steps), 1)},
            }
        )
        setup = resolve(cfg)
        self.source = make_source(setup, None if out is None else str(out))
        self.log: FeedbackLog | None = None
        try:
            self.scheduler = make_scheduler(setup) if self.source is not None else None
            setup.model = make_model(setup)
            paced = [  # what is paced by the run's length: without one it never asks, or never anneals
                f"feedback.model spreads its {setup.model.options.budget} teacher answers over the run"
                if setup.model is not None else "",
                "a budget schedule spreads its questions over the run" if cfg.feedback.schedule["name"] == "budget"
                else "",
                "weight_schedule anneals over the run" if cfg.feedback.weight_schedule else "",
            ]  # fmt: skip
            if int(total_steps) < num_envs and any(paced):
                raise ConfigError(
                    f"{next(p for p in paced if p)}: pass total_steps= (the env steps the run will take, at least "
                    f"{num_envs}); received {total_steps}"
                )
            describe = setup.pm.hook.describe_scene
            if self.source is not None and cfg.feedback.check:
                self.source.check(probe_query(setup.task, lambda t, tr: describe(task=t, transition=tr)))
            self.log = FeedbackLog(Path(out) / "feedback.jsonl") if out is not None else None
            self.loop = FeedbackLoop.from_config(
                cfg, setup.task, self.source, self.scheduler, lambda t, tr: describe(task=t, transition=tr), self.log,
                setup.model,
            )  # fmt: skip
        except BaseException:
            self.close()
            raise
        self.name = cfg.feedback.source
        self.loop.total_steps = int(total_steps) // num_envs if total_steps else 0
        self.steps = 0
        """Vector steps so far (the loop's step index)."""
        self._owned = True

    @classmethod
    def from_parts(cls, loop: FeedbackLoop, name: str, steps: int = 0) -> Teacher:
        """A teacher over a feedback loop built elsewhere (its source, scheduler and log are the
        builder's to close; :meth:`close` leaves them open). ``steps``: vector steps already taken."""
        teacher = cls.__new__(cls)
        teacher.loop, teacher.source, teacher.scheduler, teacher.log = loop, loop.source, loop.scheduler, None
        teacher.name, teacher.steps, teacher._owned = name, steps, False
        return teacher

    def step(
        self, actions: np.ndarray, rewards: np.ndarray, res: StepResult, skip: np.ndarray | None, policy: Any
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """One vector step through the loop: the shaped rewards and the per-env ``lafite`` info."""
        done = np.asarray(res.terminated, dtype=bool) | np.asarray(res.truncated, dtype=bool)
        # an env whose worker crashed (its scene is stale) is not asked, nor one the caller skips
        if res.crashed is not None:
            skip = res.crashed if skip is None else (skip | res.crashed)
        shaped = self.loop.process(
            self.steps, np.asarray(actions, dtype=np.float32).reshape(len(done), -1), rewards, res.scenes, done,
            res.reset_scenes, skip, policy() if policy is not None else None, frames=res.frames,
            reset_frames=res.reset_frames,
        )  # fmt: skip
        self.steps += 1
        queried = np.zeros(len(done), dtype=bool)
        queried[self.loop.last_queried] = True
        info = {
            "score": self.loop.last_scores.astype(np.int64),
            "feedback": (self.loop.last_feedback + (self.loop.last_advice if self.loop.advice != "off" else 0)).astype(
                np.float64
            ),
            "task_reward": np.asarray(rewards, dtype=np.float64),
        }
        return shaped, {**info, "queried": queried, "source": self.name}

    def close(self) -> None:
        """Close the log and the teacher (once: a second call does nothing)."""
        if not getattr(self, "_owned", True) or getattr(self, "_closed", False):
            return
        self._closed = True
        if getattr(self, "log", None) is not None:
            self.log.close()  # type: ignore[union-attr]
        if self.source is not None:
            self.source.close()


def refuse_stored_rewards(asynchronous: bool, credit: str, who: str = "a wrapper", advice: str = "off") -> None:
    """``feedback.asynchronous`` and ``credit: spread`` change rewards the learner has already
    stored, and ``advice: loss`` adds a pass to PPO's update; a learner outside Lafite's PPO loop
    cannot take them (one line saying so)."""
    if advice == "loss":
        raise ConfigError(
            f"advice: 'loss' adds a pass to the ppo learner's update, which {who} cannot make; use advice: "
            "reward (a reward term any learner gets)"
        )
    if asynchronous:
        raise ConfigError(
            "asynchronous: true credits verdicts to rewards already stored in the learner's rollout, which "
            f"{who} cannot reach; use asynchronous: false (the default)"
        )
    if credit == "spread":
        raise ConfigError(
            f"credit: 'spread' rewrites rewards already stored in the learner's rollout, which {who} cannot "
            "reach; use credit: queried_step (the default)"
        )


def _task_of(task: Any, env: Any, what: str) -> TaskSpec:
    if isinstance(task, TaskSpec):
        return task
    raise TypeError(
        f"{what}: expected an env made from a Lafite task (lafite_core.PandaTaskEnv, e.g. "
        f"gymnasium.make('lafite/PandaLift-v0'), or a vector env of them), received {type(env).__name__}; "
        "the teacher reads each step's info['scene'], which only a Lafite task gives"
    )


def _feedback(source: str, options: Any, schedule: Any, weight: float, reference: str, extra: dict) -> dict:
    return {"source": source, "options": options or {}, "schedule": schedule, "weight": weight,
            "reference": reference, **extra}  # fmt: skip


def _check_policy_stats(schedule: Any, policy_stats: PolicyStats | None, who: str) -> None:
    """The ``uncertainty`` schedule reads the policy at every step: without ``policy_stats`` it is refused
    before the first step, in one line."""
    if policy_stats is None and isinstance(schedule, dict) and schedule.get("name") == "uncertainty":
        key = "log_prob" if schedule.get("signal") == "surprise" else "value"
        raise ConfigError(
            f"{who}: feedback.schedule uncertainty reads the policy's {key} at every step; pass policy_stats=, "
            f'a callable returning {{"{key}": an array of one per env}} for the action about to be stepped'
        )


class FeedbackWrapper(gym.Wrapper):
    """One Lafite task env with teacher feedback in its reward (module docstring: ``info["lafite"]``).

    Args:
        source: a teacher (``lafite plugins``: ``rule_oracle``, ``llm_openai``, ``keyboard_human`` ...).
        options: its options (``feedback.options`` of a config).
        schedule: when a query exists (``feedback.schedule``; default every_k k = 4).
        weight, reference: ``feedback.weight`` and ``feedback.reference``.
        total_steps: the run's length in env steps (schedules and a feedback model's budget pace by it).
        out: a directory for ``feedback.jsonl`` (and a person's or a cache's files), or ``None``.
        policy_stats: for the ``uncertainty`` schedule: returns ``{"value": (1,), "log_prob": (1,)}``
            for the action about to be stepped.
        **feedback: any other ``feedback`` key of a config (``rules``, ``model``, ``sources``, ``check`` ...).
    """

    def __init__(
        self,
        env: gym.Env,
        source: str = "rule_oracle",
        options: dict[str, Any] | None = None,
        schedule: dict[str, Any] | None = None,
        weight: float = 1.0,
        reference: str = "since_last_verdict",
        total_steps: int = 0,
        out: str | Path | None = None,
        seed: int = 0,
        policy_stats: PolicyStats | None = None,
        **feedback: Any,
    ) -> None:
        super().__init__(env)
        task = _task_of(getattr(env.unwrapped, "task", None), env.unwrapped, "FeedbackWrapper")
        _check_policy_stats(schedule, policy_stats, "FeedbackWrapper")
        fb = _feedback(source, options, schedule, weight, reference, feedback)
        self.teacher = Teacher(task, 1, fb, total_steps, seed, out)
        self.policy_stats = policy_stats

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.teacher.loop.start([info["scene"]], step=self.teacher.steps)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        res = StepResult(obs, np.array([reward]), np.array([terminated]), np.array([truncated]), [info["scene"]],
                         [None], None, None, None)  # fmt: skip
        shaped, lafite = self.teacher.step(np.asarray(action)[None], np.array([reward]), res, None, self.policy_stats)
        info = {**info, "lafite": {k: v if isinstance(v, str) else v[0].item() for k, v in lafite.items()}}
        return obs, float(shaped[0]), terminated, truncated, info

    def close(self) -> None:
        try:
            self.teacher.close()
        finally:
            super().close()


class FeedbackVectorWrapper(gym.vector.VectorWrapper):
    """A Gymnasium ``VectorEnv`` of Lafite task envs with teacher feedback in its rewards.

    The arguments are :class:`FeedbackWrapper`'s; ``policy_stats`` returns arrays of ``num_envs``;
    ``teacher``, a :class:`Teacher` built already (the feedback arguments are then unused).
    ``infos["lafite"]`` holds one array per key (``source``: the name). Both autoreset modes
    work: same-step (``PandaVectorEnv``) and next-step (Gymnasium's default), where the step that
    resets an env is never a query.

    ``observe_anchor=True`` appends to each observation (and to an ended episode's
    ``infos["final_obs"]``) what the next verdict depends on that the task's observation lacks:
    the motion since the env's reference state and the steps since it and since the last query
    (:meth:`~lafite_core.feedback.track.EnvTrack.features`, ``anchor_size(task)`` more entries;
    zeros at an episode's first step). The sac learner's ``train.options.critic_anchor`` shows
    them to its critic only.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        source: str = "rule_oracle",
        options: dict[str, Any] | None = None,
        schedule: dict[str, Any] | None = None,
        weight: float = 1.0,
        reference: str = "since_last_verdict",
        total_steps: int = 0,
        out: str | Path | None = None,
        seed: int = 0,
        policy_stats: PolicyStats | None = None,
        teacher: Teacher | None = None,
        observe_anchor: bool = False,
        **feedback: Any,
    ) -> None:
        super().__init__(env)
        self.mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if self.mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(
                f"FeedbackVectorWrapper: autoreset_mode {self.mode} is not supported; make the vector env "
                "with autoreset_mode=AutoresetMode.SAME_STEP or NEXT_STEP"
            )
        task = _vector_task(env)
        if teacher is None:
            _check_policy_stats(schedule, policy_stats, "FeedbackVectorWrapper")
            fb = _feedback(source, options, schedule, weight, reference, feedback)
            teacher = Teacher(task, env.num_envs, fb, total_steps, seed, out)
        self.teacher = teacher
        self.policy_stats = policy_stats
        self._resetting = np.zeros(env.num_envs, dtype=bool)
        self.observe_anchor = observe_anchor
        if observe_anchor:
            try:
                self._observe_anchor(task)
            except BaseException:  # the teacher (a server, a terminal) is not left open
                teacher.close()
                raise

    def _observe_anchor(self, task: TaskSpec) -> None:
        space = self.env.single_observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"FeedbackVectorWrapper(observe_anchor=True): needs flat Box observations; received {space}"
            )
        n = anchor_size(task)
        self.single_observation_space = gym.spaces.Box(
            np.concatenate([space.low, np.full(n, -np.inf)]).astype(space.dtype),
            np.concatenate([space.high, np.full(n, np.inf)]).astype(space.dtype),
            dtype=space.dtype,  # type: ignore[arg-type]
        )
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.env.num_envs)
        self.teacher.loop.anchor_obs = np.zeros((self.env.num_envs, n), dtype=np.float32)

    def _with_anchor(self, obs: Any, ended: np.ndarray, infos: dict) -> Any:
        """``obs`` with the loop's anchor features after it (the ended episodes' in ``final_obs``)."""
        loop = self.teacher.loop
        assert loop.anchor_obs is not None and loop.final_anchor_obs is not None
        feats = loop.anchor_obs
        if self.mode == AutoresetMode.NEXT_STEP:  # an ended env's obs is its episode's last
            feats = np.where(ended[:, None], loop.final_anchor_obs, feats)
        elif "final_obs" in infos:
            final = infos["final_obs"].copy()
            for i in np.flatnonzero(ended):
                final[i] = np.concatenate([final[i], loop.final_anchor_obs[i].astype(final[i].dtype)])
            infos["final_obs"] = final
        return np.concatenate([obs, feats.astype(obs.dtype)], axis=1)

    def reset(self, *, seed: Any = None, options: dict | None = None) -> tuple[Any, dict]:
        obs, infos = self.env.reset(seed=seed, options=options)
        # a rendering PandaVectorEnv's first frames too (for teachers that look: a person's page)
        self.teacher.loop.start(list(infos["scene"]), getattr(self.env.unwrapped, "frames", None), self.teacher.steps)
        self._resetting[:] = False
        if self.observe_anchor:
            obs = np.concatenate([obs, np.zeros((len(obs), anchor_size(self.teacher.loop.task)), obs.dtype)], 1)
        return obs, infos

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        if self.mode == AutoresetMode.SAME_STEP:
            res, skip = StepResult.from_infos(obs, rewards, terminated, truncated, infos), None
        else:  # an env that ended last step resets now: its scene starts the next episode, not a query
            scenes, ended = list(infos["scene"]), np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
            reset = [scenes[i] if self._resetting[i] else None for i in range(len(scenes))]
            done = ended | self._resetting
            res = StepResult(obs, rewards, done, np.zeros_like(done), scenes, reset, None, None, None)
            skip, self._resetting = self._resetting.copy(), ended
        shaped, lafite = self.teacher.step(actions, np.asarray(rewards), res, skip, self.policy_stats)
        infos = {**infos, "lafite": lafite}
        if self.observe_anchor:
            ended = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
            obs = self._with_anchor(obs, ended, infos)
        return obs, shaped.astype(np.asarray(rewards).dtype), terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:
        try:
            self.teacher.close()
        finally:
            super().close(**kwargs)


def _vector_task(env: gym.vector.VectorEnv) -> TaskSpec:
    """The task of a vector env's envs: ``PandaVectorEnv.task``, or a ``SyncVectorEnv``'s first env's."""
    inner = getattr(env, "unwrapped", env)
    task = getattr(inner, "task", None)
    envs = getattr(inner, "envs", None)  # a SyncVectorEnv keeps its envs
    if task is None and envs:
        task = getattr(envs[0].unwrapped, "task", None)
    return _task_of(task, envs[0].unwrapped if envs else inner, "FeedbackVectorWrapper")
