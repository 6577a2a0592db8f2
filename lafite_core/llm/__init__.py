"""The LLM teacher machinery every backend shares (``llm_openai``, ``llm_vllm``), one module a role:

- :mod:`~lafite_core.llm.options`: :class:`LLMOptions` (``feedback.options``, validated) and the API key;
- :mod:`~lafite_core.llm.prompts`: the static system prompt, each question's messages (images
  included), worked examples;
- :mod:`~lafite_core.llm.protocol`: tool calls (native and the text protocol) and the answer's constraint;
- :mod:`~lafite_core.llm.client`: :class:`ChatClient`, ``POST /chat/completions`` with response
  cache, circuit breakers, retries, server choice and token accounting; ``GET /models``;
- :mod:`~lafite_core.llm.teacher`: :class:`LLMTeacher`, the ``FeedbackSource`` made of these pieces
  (judge, start-up check, self-consistency votes, log-probability verdicts);
- :mod:`~lafite_core.llm.serve`: :class:`ServerProcess`, a local server started as a child process
  and polled until it is ready (``llm_openai``'s llama.cpp server, ``llm_vllm``'s vLLM server).

Everything plugins, tests and benchmarks import is here, e.g.
``from lafite_core.llm import LLMOptions, LLMTeacher, make_llm_teacher``.
"""

from lafite_core.llm.client import Breaker, ChatClient, ResponseCache, TeacherError, reply_message
from lafite_core.llm.options import IMAGE_MODES, LLMOptions, read_api_key
from lafite_core.llm.prompts import (
    check_prompt,
    image_part,
    pick_frames,
    question_messages,
    system_prompt,
    worked_examples,
)
from lafite_core.llm.protocol import ANSWERS, GRAMMAR, TEXT_CALL, ToolProtocol, constrain_body
from lafite_core.llm.serve import ServerProcess, free_port
from lafite_core.llm.teacher import NO_LOGPROBS, LLMTeacher, make_llm_teacher

__all__ = [
    "ANSWERS",
    "GRAMMAR",
    "IMAGE_MODES",
    "NO_LOGPROBS",
    "TEXT_CALL",
    "Breaker",
    "ChatClient",
    "LLMOptions",
    "LLMTeacher",
    "ResponseCache",
    "ServerProcess",
    "TeacherError",
    "ToolProtocol",
    "check_prompt",
    "constrain_body",
    "free_port",
    "image_part",
    "make_llm_teacher",
    "pick_frames",
    "question_messages",
    "read_api_key",
    "reply_message",
    "system_prompt",
    "worked_examples",
]
