"""Lafite: LLM, human or scripted teachers giving good/bad-move feedback to RL robots.

Public API::

    from lafite_core import hookimpl, parse_verdict, Verdict, SceneState, Transition, Query
"""

from lafite_core.hookspecs import hookimpl
from lafite_core.sources import FeedbackSource, MissingExtra
from lafite_core.tasks import TaskSpec
from lafite_core.tools import ToolSpec
from lafite_core.values import Query, SceneState, Transition, Verdict
from lafite_core.verdicts import parse_verdict

__version__ = "0.1.0"

__all__ = [
    "FeedbackSource",
    "MissingExtra",
    "Query",
    "SceneState",
    "TaskSpec",
    "ToolSpec",
    "Transition",
    "Verdict",
    "hookimpl",
    "parse_verdict",
]


def _register_envs() -> None:
    from lafite_core.panda_env import register_gym_envs

    register_gym_envs()


_register_envs()
