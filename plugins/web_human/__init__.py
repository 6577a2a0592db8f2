"""web_human: a person in a browser as the teacher, seeing the robot's motion and the scene text an LLM sees."""

from lafite_core.hookspecs import hookimpl
from lafite_web_human.teacher import WebOptions, WebTeacher, make_source

__all__ = ["WebOptions", "WebTeacher", "make_source"]


@hookimpl
def register_feedback_sources(register):
    register("web_human", make_source)
