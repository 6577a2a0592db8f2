"""keyboard_human: a person at the keyboard as the teacher, seeing the same scene text an LLM sees."""

from lafite_core.hookspecs import hookimpl
from lafite_keyboard_human.teacher import HumanOptions, KeyboardTeacher, make_source

__all__ = ["HumanOptions", "KeyboardTeacher", "make_source"]


@hookimpl
def register_feedback_sources(register):
    register("keyboard_human", make_source)
