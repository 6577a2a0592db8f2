"""The LLM teacher machinery every backend shares (``llm_openai``, ``llm_vllm``).

Everything plugins, tests and benchmarks import is re-exported here, so
``from lafite_core.llm import LLMOptions, LLMTeacher, make_llm_teacher`` keeps working.
"""

from lafite_core.llm.teacher import (
    ANSWERS,
    GRAMMAR,
    IMAGE_MODES,
    NO_LOGPROBS,
    LLMOptions,
    LLMTeacher,
    TeacherError,
    check_prompt,
    image_part,
    make_llm_teacher,
    pick_frames,
    read_api_key,
    worked_examples,
)

__all__ = [
    "ANSWERS",
    "GRAMMAR",
    "IMAGE_MODES",
    "NO_LOGPROBS",
    "LLMOptions",
    "LLMTeacher",
    "TeacherError",
    "check_prompt",
    "image_part",
    "make_llm_teacher",
    "pick_frames",
    "read_api_key",
    "worked_examples",
]
