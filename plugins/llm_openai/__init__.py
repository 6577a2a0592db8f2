"""llm_openai: an LLM teacher over the OpenAI Chat Completions API.

Works with any compatible server: OpenAI, Azure OpenAI, llama.cpp's server, Ollama, LM Studio.
``base_url`` comes from ``feedback.options.base_url``, else ``OPENAI_BASE_URL``, else OpenAI;
the key from the variable named by ``api_key_env`` (default ``OPENAI_API_KEY``) or ``key_file``.
"""

from lafite_core.feedback.sources import MissingExtra
from lafite_core.hookspecs import hookimpl
from lafite_core.llm.options import LLMOptions

try:
    import httpx  # noqa: F401
except ImportError:
    raise MissingExtra("llm_openai", "httpx", "openai") from None

DEFAULT_BASE_URL = "https://api.openai.com/v1"


def make_source(task, options, ctx=None):
    from lafite_core.llm import LLMTeacher, make_llm_teacher

    return make_llm_teacher(LLMTeacher, "llm_openai", DEFAULT_BASE_URL, task, options, ctx)


make_source.options = LLMOptions  # type: ignore[attr-defined]  # declared options, for `lafite plugins --json` (LLMOptions.from_dict parses them)


@hookimpl
def register_feedback_sources(register):
    register("llm_openai", make_source)
