"""A run's setup from a :class:`~lafite_core.config.Config`: names checked against what the plugins
registered, the teacher and its scheduler built, the env arguments.

:mod:`lafite_core.training.train` builds every run from these (and re-exports them); ``lafite
judge-bench`` and ``lafite eval`` use them too.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Any

from lafite_core.config import Config, ConfigError
from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.sources import FeedbackSource, SourceContext
from lafite_core.plugins import Registry, collect_registry, make_plugin_manager


@dataclass
class Setup:
    """Everything a run is built from, resolved from a :class:`Config`."""

    cfg: Config
    task: TaskSpec
    registry: Registry
    pm: Any
    model: Any = None
    """The run's feedback model (:func:`make_model`), once built."""


def resolve(cfg: Config, pm: Any = None) -> Setup:
    """Check names against what the plugins registered; errors list the valid names."""
    pm = pm or make_plugin_manager()
    registry = collect_registry(pm)
    if cfg.task not in registry.tasks:
        raise ConfigError(f"task: unknown task {cfg.task!r}; valid tasks are {sorted(registry.tasks)}")
    src = cfg.feedback.source
    if src != "none" and src not in registry.sources:
        inactive = {p.name: p for p in getattr(pm, "lafite_inactive", [])}
        hint = f" (plugin {src!r} is installed but inactive: {inactive[src].reason})" if src in inactive else ""
        if not hint and os.environ.get("LAFITE_LOAD_PLUGINS"):
            hint = f" (LAFITE_LOAD_PLUGINS={os.environ['LAFITE_LOAD_PLUGINS']} loads only those plugins)"
        raise ConfigError(
            f"feedback.source: unknown source {src!r}{hint}; valid sources are {['none', *sorted(registry.sources)]}"
        )
    name = cfg.feedback.schedule["name"]
    if name not in registry.schedulers:
        raise ConfigError(
            f"feedback.schedule.name: unknown scheduler {name!r}; valid schedulers are {sorted(registry.schedulers)}"
        )
    if cfg.train.learner not in registry.learners:
        raise ConfigError(
            f"train.learner: unknown learner {cfg.train.learner!r}; valid learners are {sorted(registry.learners)}"
        )
    check_device(cfg.train.device)
    # every teacher, the scene text and the prompt judge by the run's rules (feedback.rules)
    return Setup(cfg, registry.tasks[cfg.task].with_rules(cfg.feedback.rules), registry, pm)


def check_device(device: str) -> None:
    """``train.device`` names a torch device this machine has, or a one-line :class:`ConfigError`."""
    import torch

    try:
        kind = torch.device(device).type
    except (RuntimeError, TypeError):
        raise ConfigError(
            f"train.device: expected a torch device such as 'cpu', 'cuda' or 'cuda:1', received {device!r}"
        ) from None
    present = {"cuda": torch.cuda.is_available(), "mps": torch.backends.mps.is_available()}.get(kind, True)
    if not present:
        raise ConfigError(
            f"train.device: {device!r}, but this torch ({torch.__version__}) sees no {kind} device; "
            "use train.device=cpu, or install a torch build for it"
        )


def check_sources(setup: Setup) -> None:
    """Every ``feedback.sources`` entry names a registered source or an installed plugin (one
    inactive for a missing extra, or left out by ``LAFITE_LOAD_PLUGINS``): a misspelt one would be ignored."""
    from importlib.metadata import entry_points

    from lafite_core.plugins import ENTRY_POINT_GROUP

    installed = {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}
    unknown = sorted(set(setup.cfg.feedback.sources) - set(setup.registry.sources) - installed)
    if unknown:
        raise ConfigError(
            f"feedback.sources.{unknown[0]}: unknown source; valid sources are {sorted(setup.registry.sources)}"
        )


def make_source(setup: Setup, run_dir: str | None = None) -> FeedbackSource | None:
    fb = setup.cfg.feedback
    if fb.source == "none":
        return None
    ctx = SourceContext(
        tools=dict(setup.registry.tools),
        parse_verdict=lambda text: setup.pm.hook.parse_verdict(text=text),
        prompts=dict(fb.prompts),
        run_dir=run_dir,
        sources=dict(setup.registry.sources),
        describe=lambda task, tr: setup.pm.hook.describe_scene(task=task, transition=tr),
        seed=setup.cfg.train.seed,
        advice=fb.advice != "off",
        parse_advice=lambda text: setup.pm.hook.parse_advice(text=text),
    )
    try:
        return setup.registry.sources[fb.source](setup.task, fb.source_options(), ctx)
    except (TypeError, ValueError) as exc:
        raise ConfigError(_where_set(str(exc).splitlines()[0], fb)) from None


def _where_set(message: str, fb: Any) -> str:
    """A source's option error names ``feedback.options.KEY``; say ``feedback.sources.SOURCE.KEY``
    where that is where the key was written.

    Example:
        >>> from types import SimpleNamespace
        >>> fb = SimpleNamespace(source="mine", options={}, sources={"mine": {"move": -1}})
        >>> _where_set("feedback.options.move: must be > 0", fb)
        'feedback.sources.mine.move: must be > 0'
    """
    m = re.match(r"feedback\.options\.(\w+)", message)
    if m and m.group(1) not in fb.options and m.group(1) in (fb.sources.get(fb.source) or {}):
        return f"feedback.sources.{fb.source}.{m.group(1)}" + message[m.end() :]
    return message


def make_scheduler(setup: Setup) -> Any:
    options = {k: v for k, v in setup.cfg.feedback.schedule.items() if k != "name"}
    try:
        return setup.registry.schedulers[setup.cfg.feedback.schedule["name"]](setup.cfg.env.num_envs, options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc).splitlines()[0]) from None


def make_model(setup: Setup) -> Any:
    """The feedback model ``feedback.model`` asks for (``None``: none, or no teacher to learn from)."""
    from lafite_core.feedback.asking import make_asker

    cfg = setup.cfg
    if not cfg.feedback.model or cfg.feedback.source == "none":
        return None
    try:
        advice = cfg.feedback.advice != "off"
        return make_asker(setup.task, cfg.feedback.model, setup.registry.models, cfg.train.seed, advice)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc).splitlines()[0]) from None


def check_run_config(cfg: Config, pm: Any = None) -> None:
    """Everything ``lafite train`` checks before it starts workers: names, the learner's settings,
    source and scheduler options.

    Raises :class:`ConfigError` with one line; builds (and closes) the teacher, so a
    teacher that starts a server (``llm_vllm`` with ``serve``) starts it here.
    """
    setup = resolve(cfg, pm)
    check_sources(setup)
    setup.registry.learners[cfg.train.learner].verify(cfg)
    source = make_source(setup)
    try:
        if source is not None:
            make_scheduler(setup)
            make_model(setup)
    finally:
        if source is not None:
            source.close()


def env_kwargs(cfg: Config, task: TaskSpec, source: FeedbackSource | None = None) -> dict[str, Any]:
    """``PandaTaskEnv`` arguments; they render a camera when ``env.render`` is set or ``source`` wants frames."""
    kwargs = {
        "task": task,
        "success_reward": cfg.env.success_reward,
        "horizon": cfg.env.horizon,
        "control_freq": cfg.env.control_freq,
        "physics": cfg.env.physics,
    }
    render = cfg.env.render_options(bool(getattr(source, "wants_frames", False)))
    if render is not None:
        kwargs.update(render_mode="rgb_array", **render)
    return kwargs
