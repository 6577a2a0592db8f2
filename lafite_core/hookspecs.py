"""The hooks a Lafite plugin can implement (pluggy project name ``lafite``).

Each hook is documented in ``docs/hooks.md``; ``tests/test_hookspecs.py`` fails if one is not.
"""

from __future__ import annotations

from pluggy import HookimplMarker, HookspecMarker

hookspec = HookspecMarker("lafite")
hookimpl = HookimplMarker("lafite")


@hookspec
def register_feedback_sources(register):
    """Register teachers: ``register(name, factory)``; ``factory(task, options, ctx) -> FeedbackSource``."""


@hookspec
def register_tasks(register):
    """Register tasks: ``register(TaskSpec)`` (robosuite env, objects, phases, prompts, oracle rules)."""


@hookspec
def register_tools(register):
    """Register tools a teacher may call on a scene: ``register(ToolSpec)``."""


@hookspec
def register_schedulers(register):
    """Register query schedules: ``register(name, factory)``; ``factory(num_envs, options) -> Scheduler``."""


@hookspec
def register_feedback_models(register):
    """Register feedback models: ``register(name, factory)``; ``factory(task, options, seed) -> FeedbackModel``."""


@hookspec
def register_learners(register):
    """Register learners (``train.learner``): ``register(Learner)``, a
    :class:`~lafite_core.training.learners.Learner` that trains a run's policy and loads it back."""


@hookspec(firstresult=True)
def describe_scene(task, transition):
    """Return the text a teacher reads for ``transition`` on ``task`` (a ``TaskSpec``).

    Stops at the first non-None result; the core's default is registered last.
    """


@hookspec(firstresult=True)
def parse_verdict(text):
    """Turn a teacher's reply ``text`` into a ``Verdict`` (+1 / -1 / 0).

    Stops at the first non-None result; the core's default is registered last.
    """


@hookspec(firstresult=True)
def parse_advice(text):
    """The corrective advice in a teacher's reply ``text``: ``(dx, dy, dz, gripper)`` signs, or
    ``None`` where it gives none or is ambiguous (never a guessed direction).

    Asked only when a run uses advice (``feedback.advice``). Stops at the first non-None result;
    the core's default (:func:`lafite_core.feedback.advice.parse_advice`, a ``next:`` line) is
    registered last.
    """
