"""Configuration: YAML to typed, validated objects.

Unknown keys, wrong types and out-of-range values fail with one line naming the key path,
the value received and what is valid. The ``train.rsl_rl`` block is passed to rsl-rl's
``OnPolicyRunner`` unchanged (merged over Lafite's defaults).

Example:
    >>> cfg = config_from_dict({"task": "lift", "train": {"total_steps": 4000}})
    >>> cfg.feedback.schedule
    {'name': 'every_k', 'k': 4}
    >>> config_from_dict({"trian": {}})
    Traceback (most recent call last):
    ...
    lafite_core.config.ConfigError: trian: unknown key; valid keys are ['env', 'eval', 'feedback', 'task', 'train']
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lafite_core.envs.panda_env import PHYSICS
from lafite_core.envs.vector_env import resolve_workers
from lafite_core.feedback.advice import ADVICE_MODES
from lafite_core.feedback.reference import REFERENCES
from lafite_core.feedback.rules import RULE_KEYS, Rules
from lafite_core.feedback.weights import CREDITS, WeightSchedule
from lafite_core.options import CONFIG, option, parse_options
from lafite_core.plugins import get_task
from lafite_core.rsl_rl_defaults import check_rsl_rl, default_rsl_rl, merge_rsl_rl
from lafite_core.yaml_strict import load_yaml, yaml_error


class ConfigError(ValueError):
    """A configuration mistake; its message is one line a user can act on."""


def _any(value: Any, path: str) -> Any:
    return value  # checked with the other fields in config_from_dict


def _rsl_rl(value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: expected a mapping, received {value!r}")
    merged = merge_rsl_rl(value)
    check_rsl_rl(merged, path)
    return merged


def _schedule(value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: expected a mapping, received {value!r}")
    default = FeedbackConfig().schedule
    same = value.get("name", default["name"]) == default["name"]
    return {**default, **value} if same else dict(value)


@dataclass
class EnvConfig:
    num_envs: int = option(16, ge=1)
    """Parallel environments."""
    workers: int | str = option("auto", convert=_any)
    """Worker processes that step them: a number, or ``auto`` (one per available core, at most ``num_envs``)."""
    physics: str = option("fast", choices=PHYSICS)
    """``fast``: Lafite's control loop, robosuite 1.5.2's control law exactly, ~6-8x faster;
    ``robosuite``: robosuite's own stepping (the reference)."""
    stagger: bool = False
    """Start env ``i``'s first episode ``i * horizon / num_envs`` steps short, so that resets and
    every-k queries do not all fall on the same vector step (rsl-rl's ``init_at_random_ep_len`` idea)."""
    groups: int = option(1, ge=1)
    """PPO's rollout overlaps the learner's work with stepping: the workers step in this many groups,
    each sent its next actions while the others step (:mod:`lafite_core.training.grouped`); 1: not.
    At most ``workers``; the ``ppo`` learner only."""
    success_reward: float = option(100.0, ge=0)
    """Reward on the step that solves the task (the episode then terminates)."""
    horizon: int | None = option(None, ge=1)
    """Steps before an episode is truncated; unset: the task's own (100; 200 for pick_place_can and
    nut_assembly_square, whose scripted solutions take over 100). A loaded config always holds the number."""
    control_freq: int = option(20, ge=1)
    """Controller frequency in Hz."""
    max_worker_restarts: int = option(10, ge=0)
    """Crashed env workers replaced in one run before it stops with an error."""
    render: dict[str, Any] = field(default_factory=dict)
    """Camera frames while training, for teachers that look at the robot (a person in a browser,
    a vision-language model): ``{camera: frontview, width: 128, height: 128}``. Empty (the
    default): no rendering, so training speed is untouched, unless the source sets
    ``wants_frames`` (then it renders with these defaults). Costs ~10-50 ms per env and step."""

    def render_options(self, wanted: bool = False) -> dict[str, Any] | None:
        """The camera settings to render with, or ``None`` when nothing renders."""
        if not self.render and not wanted:
            return None
        return {**RENDER_DEFAULTS, **self.render}


RENDER_DEFAULTS: dict[str, Any] = {"camera": "frontview", "width": 128, "height": 128}


@dataclass
class FeedbackConfig:
    source: str = "rule_oracle"
    """A registered feedback source (``lafite plugins``), or ``none`` for the sparse baseline."""
    weight: float = option(1.0, ge=0)
    """``w`` in ``r = r_env + w * score``."""
    reference: str = option("since_last_verdict", choices=REFERENCES)
    """What a query compares against: ``since_last_verdict`` (anchored) or ``since_last_query`` (paper)."""
    schedule: dict[str, Any] = option(default_factory=lambda: {"name": "every_k", "k": 4}, convert=_schedule)
    """A registered scheduler (``name``) and its options."""
    options: dict[str, Any] = field(default_factory=dict)
    """Options of the feedback source (see its docs); they override its entry in ``sources``."""
    sources: dict[str, Any] = field(default_factory=dict)
    """Options per source, by name (``{rule_oracle: {move: 0.02}, llm_openai: {base_url: ...}}``):
    the named ``source`` gets its entry, so ``--set feedback.source=X`` switches teachers cleanly."""

    def source_options(self) -> dict[str, Any]:
        """The options the named source gets: its ``sources`` entry, then ``options`` over it."""
        return {**(self.sources.get(self.source) or {}), **self.options}

    rules: dict[str, Any] = field(default_factory=dict)
    """The teaching rules' thresholds over the task's own (``move``, ``near``, ``angle``, ``close_xy``,
    ``events_once``, ``near_move``, ``from_above``, ``grasp_xy``;
    :class:`~lafite_core.feedback.rules.Rules`): the rule oracle judges by them and the scene text
    and the LLM's evaluator prompt state them, whichever teacher is asked. Written as the rule
    oracle's options (``sources: {rule_oracle: {move: 0.02}}``, the older spelling) they are moved
    here."""
    prompts: dict[str, str] = field(default_factory=dict)
    """LLM prompt files overriding the task's own: ``{observer: path, evaluator: path}``."""
    weight_schedule: dict[str, Any] = field(default_factory=dict)
    """Anneal ``weight``: ``{final: 0.0, start: 0.5, end: 1.0, shape: linear|cosine}`` (fractions of training)."""
    credit: str = option("queried_step", choices=CREDITS)
    """Where a verdict's reward goes: ``queried_step`` (the paper) or ``spread`` over the steps since the last query."""
    asynchronous: bool = False
    """Ask without waiting: the envs step on while the teacher thinks, and each verdict is credited
    to the step it judged before PPO's update (:mod:`lafite_core.feedback.pending`). For teachers
    that wait on a server (LLMs); an env is not asked again while its question is unanswered.
    Needs ``credit: queried_step`` and no ``model``."""
    model: dict[str, Any] = field(default_factory=dict)
    """A feedback model that learns the teacher's verdicts and answers the scheduled queries the
    teacher is not asked: ``{budget: 1000}`` asks the teacher 1,000 questions, where the model is
    least sure (:class:`~lafite_core.feedback.ask_options.AskOptions`, and the model's own options, e.g.
    :class:`~lafite_core.feedback.model.EnsembleOptions`). Empty (the default): the teacher gets
    every query."""
    advice: str = option("off", choices=ADVICE_MODES)
    """Corrective advice (:mod:`lafite_core.feedback.advice`): ``off``; ``reward``: teachers that can
    advise do, and each action until the env's next query earns ``advice_weight`` x its agreement;
    ``loss`` (the ppo learner): an auxiliary loss pulls the policy's mean action toward the action
    taken plus ``advice_step`` along the advice, weighted ``advice_weight`` annealed to 0."""
    advice_weight: float = option(0.1, ge=0)
    """The advice term's weight per step (agreement is in [-1, 1]); with ``loss``, the loss's weight
    at the run's start."""
    advice_step: float = option(0.2, gt=0, le=2)
    """``loss``: how far along each advised axis the corrected action lies from the action taken
    (D-COACH's error magnitude; actions are in [-1, 1])."""
    check: bool = True
    """Ask the teacher one made-up query before training and stop with one line if it cannot answer
    (server down, model not served, an answer that does not parse)."""
    max_error_rate: float = option(0.9, ge=0, le=1)
    """Stop the run (resumably, exit 3) when more than this fraction of the queries of the last
    ``ERROR_WINDOW`` iterations failed: by default a teacher that failed on (nearly) every recent
    query; 1.0 never stops. Above 10% a warning is logged once."""


@dataclass
class TrainConfig:
    total_steps: int = option(200_000, ge=1)
    """Environment steps (all envs together); rounded up to whole PPO iterations."""
    seed: int = 0
    """Seeds torch, the policy and the envs (env i gets seed + i)."""
    device: str = "cpu"
    """Torch device for PPO."""
    rsl_rl: dict[str, Any] = option(default_factory=default_rsl_rl, convert=_rsl_rl)
    """Passed to ``rsl_rl.runners.OnPolicyRunner`` (merged over the defaults); the ``ppo`` learner's settings."""
    learner: str = "ppo"
    """A registered learner (``lafite plugins``): ``ppo`` (rsl-rl's PPO, set by ``rsl_rl``) or ``sac``
    (Stable-Baselines3's SAC, set by ``options``; ``pip install "lafite[sb3]"``)."""
    options: dict[str, Any] = field(default_factory=dict)
    """Options of a learner other than ``ppo`` (``sac``: :mod:`lafite_core.training.offpolicy`)."""


@dataclass
class EvalConfig:
    episodes: int = option(100, ge=0)
    """Deterministic evaluation episodes after training (teacher off)."""
    seed: int = 1_000_000
    """Seed of the first evaluation episode (fresh: far from training seeds)."""
    video: bool = False
    """Also write ``eval.mp4`` after training: the first ``video_episodes`` evaluation episodes."""
    video_episodes: int = option(3, ge=1)
    camera: str = "frontview"
    """robosuite camera of the video (frontview, agentview, sideview, birdview, ...)."""
    video_size: int = option(256, ge=16, le=2048)
    """Frame width and height in pixels."""

    def video_options(self) -> dict[str, Any]:
        return {"camera": self.camera, "size": self.video_size}


@dataclass
class Config:
    task: str = "lift"
    """A registered task: lift, stack, door, pick_place_can, nut_assembly_square, or a plugin's."""
    env: EnvConfig = field(default_factory=EnvConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _check_asynchronous(fb: FeedbackConfig) -> None:
    if fb.asynchronous and (fb.credit != "queried_step" or fb.model):
        what = "feedback.model" if fb.model else f"credit: {fb.credit}"
        raise ConfigError(
            f"feedback.asynchronous: true does not combine with {what} (a verdict that arrives later is "
            "credited to the step it judged); set feedback.credit: queried_step and no feedback.model, "
            "or asynchronous: false"
        )


def config_from_dict(data: dict[str, Any]) -> Config:
    """Validate a plain dict (as loaded from YAML) into a :class:`Config`."""
    if not isinstance(data, dict):  # (an empty file is loaded as {} by load_config, not here)
        raise ConfigError(f"the config: expected a mapping, received {data!r}")
    try:
        cfg = parse_options(Config, data, "", CONFIG)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    sched = cfg.feedback.schedule
    if "name" not in sched or not isinstance(sched["name"], str):
        raise ConfigError(f"feedback.schedule.name: expected a scheduler name, received {sched.get('name')!r}")
    for key, value in cfg.feedback.prompts.items():
        if key not in ("observer", "evaluator") or not isinstance(value, str):
            raise ConfigError(
                f"feedback.prompts.{key}: expected observer/evaluator: <path to a text file>, received {value!r}"
            )

    for name, opts in cfg.feedback.sources.items():
        if not isinstance(opts, dict):
            raise ConfigError(
                f"feedback.sources.{name}: expected a mapping of that source's options, received {opts!r}"
            )

    _move_rules(cfg.feedback)
    _check_asynchronous(cfg.feedback)
    if cfg.feedback.model:
        from lafite_core.feedback.ask_options import split_model

        try:
            split_model(cfg.feedback.model)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if cfg.env.horizon is None:
        try:
            cfg.env.horizon = get_task(cfg.task).horizon
        except ValueError as exc:
            raise ConfigError(f"task: {exc}") from None
    try:
        resolve_workers(cfg.env.workers, cfg.env.num_envs)
    except ValueError:
        raise ConfigError(f"env.workers: expected 'auto' or an integer >= 1, received {cfg.env.workers!r}") from None
    for key, value in cfg.env.render.items():
        if key not in RENDER_DEFAULTS:
            raise ConfigError(f"env.render.{key}: unknown key; valid keys are {sorted(RENDER_DEFAULTS)}")
        if key == "camera" and not isinstance(value, str):
            raise ConfigError(f"env.render.camera: expected a camera name such as frontview, received {value!r}")
        if key != "camera" and (isinstance(value, bool) or not isinstance(value, int) or not 16 <= value <= 2048):
            raise ConfigError(f"env.render.{key}: expected an integer number of pixels in 16..2048, received {value!r}")
    try:
        WeightSchedule.from_dict(cfg.feedback.weight_schedule)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return cfg


def _move_rules(fb: FeedbackConfig) -> None:
    """Rule thresholds given as the rule oracle's options (the older spelling) become ``feedback.rules``;
    then ``feedback.rules`` is checked against :class:`~lafite_core.feedback.rules.Rules`."""
    if not isinstance(fb.rules, dict):
        raise ConfigError(f"feedback.rules: expected a mapping of rule thresholds, received {fb.rules!r}")
    places = [fb.sources.get("rule_oracle")] + ([fb.options] if fb.source == "rule_oracle" else [])
    found: dict[str, Any] = {}
    for opts in places:
        if isinstance(opts, dict):
            found.update({key: opts.pop(key) for key in [k for k in opts if k in RULE_KEYS]})
    for key, value in found.items():
        if key in fb.rules and fb.rules[key] != value:
            raise ConfigError(
                f"feedback.rules.{key} is {fb.rules[key]!r} but the rule oracle's options say {value!r}; "
                f"write it once, as feedback.rules.{key}"
            )
        fb.rules[key] = value
    try:
        parse_options(Rules, fb.rules, "feedback.rules", CONFIG)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def flat_keys(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config dict as dotted keys: ``{"train": {"seed": 0}}`` -> ``{"train.seed": 0}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flat_keys(v, key + "."))
        else:
            out[key] = v
    return out


def differing_keys(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The dotted keys whose values differ between two nested config dicts, sorted.

    Example:
        >>> differing_keys({"train": {"seed": 0, "total_steps": 8}}, {"train": {"seed": 1, "total_steps": 8}})
        ['train.seed']
    """
    fa, fb = flat_keys(a), flat_keys(b)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply ``KEY=VALUE`` (dotted key, YAML value) to a raw config dict in place.

    Example:
        >>> d = {}
        >>> apply_override(d, "train.total_steps=4000")
        >>> d
        {'train': {'total_steps': 4000}}
    """
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE, e.g. train.total_steps=4000")
    key, raw = assignment.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {assignment!r}: expected a dotted key such as feedback.weight")
    try:
        value = load_yaml(raw) if raw.strip() else ""  # a key given twice inside the value too
    except yaml.YAMLError as exc:
        why = re.sub(r" \(first on line \d+\)$", "", getattr(exc, "problem", None) or exc.__class__.__name__)
        raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML ({why})") from None
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        if not isinstance(node.get(part, {}), dict):
            raise ConfigError(f"--set {key}: {part!r} is not a mapping")
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def load_config(path: str | os.PathLike[str] | None, overrides: list[str] = ()) -> Config:  # type: ignore[assignment]
    """Load a YAML config file (safely), apply ``--set`` overrides, validate."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file {str(p)!r} not found")
        try:
            loaded = load_yaml(p.read_text(encoding="utf-8"))  # a key given twice is an error
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: {yaml_error(exc)}") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{p}: expected a mapping at the top level, received {type(loaded).__name__}")
        data = loaded
    for assignment in overrides:
        apply_override(data, assignment)
    return config_from_dict(data)


def dump_config(cfg: Config) -> str:
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)
