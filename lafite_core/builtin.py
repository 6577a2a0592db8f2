"""The core's own hook implementations: tasks, replay, the distance tool, every_k, the ensemble model, the
learners (ppo, sac, tqc, crossq), the default describer and parser."""

from __future__ import annotations

from lafite_core.hookspecs import hookimpl


@hookimpl
def register_tasks(register):
    from lafite_core.envs.tasks import BUILTIN_TASKS

    for task in BUILTIN_TASKS.values():
        register(task)


@hookimpl
def register_feedback_sources(register):
    from lafite_core.feedback.replay import make_replay

    register("replay", make_replay)


@hookimpl
def register_tools(register):
    from lafite_core.feedback.tools import DISTANCE

    register(DISTANCE)


@hookimpl
def register_schedulers(register):
    from lafite_core.feedback.schedulers import BUILTIN

    for name, factory in BUILTIN.items():
        register(name, factory)


@hookimpl
def register_feedback_models(register):
    from lafite_core.feedback.model import BUILTIN

    for name, factory in BUILTIN.items():
        register(name, factory)


@hookimpl
def register_learners(register):
    from lafite_core.training.learners import BUILTIN

    for learner in BUILTIN:
        register(learner)


@hookimpl(trylast=True)
def describe_scene(task, transition):
    from lafite_core.feedback.describe import describe_transition

    return describe_transition(task, transition)


@hookimpl(trylast=True)
def parse_verdict(text):
    from lafite_core.feedback.verdicts import parse_verdict as default

    return default(text)


@hookimpl(trylast=True)
def parse_advice(text):
    from lafite_core.feedback.advice import parse_advice as default

    return default(text)
