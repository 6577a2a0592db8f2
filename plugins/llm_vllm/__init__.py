"""llm_vllm: an LLM teacher on vLLM's OpenAI-compatible server, using what vLLM adds.

- ``structured_outputs: {choice: ["good move", "bad move"]}`` forces the final answer (on by default);
- prefix caching: the static prompts come first in every request;
- continuous batching: all queries of a step are sent concurrently;
- optionally starts the server itself (``serve: {model: ..., args: [...]}``) and waits for ``/health``.
"""

from lafite_core.feedback.sources import MissingExtra
from lafite_core.hookspecs import hookimpl

try:
    import httpx  # noqa: F401
except ImportError:
    raise MissingExtra("llm_vllm", "httpx", "vllm") from None

from lafite_vllm.teacher import VLLMTeacher, make_source  # noqa: E402

__all__ = ["VLLMTeacher", "make_source"]


@hookimpl
def register_feedback_sources(register):
    register("llm_vllm", make_source)
