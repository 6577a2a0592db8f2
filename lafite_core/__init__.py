"""Lafite: LLM, human or scripted teachers giving good/bad-move feedback to RL robots.

Everything a plugin needs is importable from ``lafite_core`` itself (docs/api.md lists it)::

    from lafite_core import FeedbackSource, Query, Verdict, hookimpl, declare_options, option
"""

from typing import Any

from lafite_core.envs import scenes
from lafite_core.envs.panda_env import PandaTaskEnv, register_gym_envs
from lafite_core.envs.tasks import BUILTIN_TASKS, TaskSpec
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.model import FeedbackModel, transition_features
from lafite_core.feedback.rules import Rules
from lafite_core.feedback.schedulers import ScheduleContext, Scheduler
from lafite_core.feedback.sources import (
    FeedbackSource,
    MissingExtra,
    SourceContext,
    StopTraining,
    TeacherUnavailable,
    check_options,
)
from lafite_core.feedback.tools import ToolSpec
from lafite_core.feedback.verdicts import parse_verdict
from lafite_core.hookspecs import hookimpl
from lafite_core.options import declare_options, describe_options, option, parse_options
from lafite_core.plugins import collect_registry, get_task, make_plugin_manager
from lafite_core.values import Query, SceneState, Transition, Verdict

__version__ = "0.1.0"

__all__ = [
    "BUILTIN_TASKS",
    "FeedbackModel",
    "FeedbackSource",
    "FeedbackVectorWrapper",
    "FeedbackWrapper",
    "LLMOptions",
    "LafitePPO",
    "MissingExtra",
    "Query",
    "Rules",
    "SceneState",
    "ScheduleContext",
    "Scheduler",
    "SourceContext",
    "StopTraining",
    "TaskSpec",
    "TeacherUnavailable",
    "ToolSpec",
    "Transition",
    "Verdict",
    "PandaTaskEnv",
    "check_options",
    "collect_registry",
    "declare_options",
    "describe_options",
    "describe_transition",
    "get_task",
    "hookimpl",
    "make_llm_teacher",
    "make_plugin_manager",
    "option",
    "parse_options",
    "parse_verdict",
    "register_gym_envs",
    "scenes",
    "transition_features",
]

_LAZY = {  # importing these pulls in torch / httpx: only when asked for
    "LafitePPO": "lafite_core.training.ppo",
    "LLMOptions": "lafite_core.llm",
    "make_llm_teacher": "lafite_core.llm",
    "FeedbackWrapper": "lafite_core.wrappers",
    "FeedbackVectorWrapper": "lafite_core.wrappers",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lafite_core' has no attribute {name!r}")


register_gym_envs()
