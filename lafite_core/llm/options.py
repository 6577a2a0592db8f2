"""``feedback.options`` of an LLM teacher: :class:`LLMOptions`, validated, and the API key.

Every error names the option, the value and what is valid, e.g.

    >>> LLMOptions.from_dict("feedback.options", {"tools": "sometimes"})
    Traceback (most recent call last):
    ...
    ValueError: feedback.options.tools: expected one of ['native', 'text', 'none'], received 'sometimes'
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lafite_core.options import option, parse_options

IMAGE_MODES = ("none", "first_last", "all")


@dataclass
class LLMOptions:
    """``feedback.options`` of an LLM source (validated; unknown keys are errors)."""

    model: str = "judge"
    """The model name the server serves (``/v1/models``)."""
    base_url: str | list[str] | None = option(None, convert=lambda v, path: _urls(v, path))
    """Server URL up to ``/v1``; default from ``OPENAI_BASE_URL``, else the backend's default. A list
    spreads the queries over several servers (least outstanding requests first; a failing one is
    left out for ``breaker_cooldown_s``)."""
    api_key_env: str = "OPENAI_API_KEY"
    """Environment variable that holds the API key (keys never go into configs)."""
    key_file: str | None = None
    """File whose content is the API key (used when the environment variable is unset)."""
    temperature: float = 0.0
    """Sampling temperature; 0 (the default) answers deterministically and lets the cache work."""
    max_tokens: int = option(48, ge=1)
    """Most tokens of one reply (the answer is a few words; tool rounds need more)."""
    concurrency: int = option(16, ge=1)
    """Requests in flight at once (all queries of a step are sent together)."""
    timeout_s: float = option(30.0, ge=0)
    """Seconds one request may take before it counts as failed (and is retried)."""
    retries: int = option(3, ge=0)
    """Retries of a failed request (timeouts, HTTP 5xx, connection errors), with backoff."""
    backoff_s: float = option(0.5, ge=0)
    """First wait before a retry; doubled each time up to ``max_backoff_s``."""
    max_backoff_s: float = 8.0
    """Longest wait between retries."""
    breaker_failures: int = option(8, ge=0)
    """Consecutive failed queries that open the circuit breaker."""
    breaker_cooldown_s: float = 15.0
    """Seconds an open circuit breaker (or a failing server of several) is left out."""
    cache: bool = True
    """Reuse responses to identical requests (only at temperature 0)."""
    cache_size: int = option(4096, ge=1)
    """Most responses the cache keeps (the least recently used go first); it is saved in ``resume.pt``."""
    tools: str = option("text", choices=("native", "text", "none"))
    """``native`` (OpenAI tool calls), ``text`` (the model writes ``distance(a, b)``) or ``none``."""
    max_tool_rounds: int = option(2, ge=0)
    """Tool calls (``distance(a, b)``) the model may make before it must answer."""
    constrain: str = option("none", choices=("none", "grammar", "structured_outputs"))
    """Force the final answer: ``none``, ``grammar`` (llama.cpp), ``structured_outputs`` (vLLM)."""
    samples: int = option(1, ge=1)
    """Self-consistency: answers drawn per query (needs ``temperature`` > 0); the majority verdict wins."""
    min_agreement: float = option(0.5, ge=0, le=1)
    """With ``samples`` > 1: abstain (0) unless this fraction of the samples agree on the winning sign."""
    verdict: str = option("text", choices=("text", "logprobs"))
    """How the answer becomes a verdict: ``text`` (``parse_verdict`` on the reply) or ``logprobs``
    (P(good move) vs P(bad move) at the answer's first distinguishing token)."""
    min_margin: float = option(0.2, ge=0, le=1)
    """With ``verdict: logprobs``: abstain (0) unless P(good) and P(bad) differ by more than this."""
    top_logprobs: int = option(20, ge=1, le=20)
    """With ``verdict: logprobs``: alternatives the server returns per token (1-20)."""
    examples: int = option(0, ge=0)
    """Worked examples in the static prompt: scripted transitions judged by the rule oracle, drawn
    once per run (:mod:`lafite_core.llm.examples`); 0: none."""
    examples_file: str | None = None
    """Your own examples instead: a YAML list of ``{scene, answer, reason}`` (the first ``examples``
    of them when ``examples`` > 0)."""
    images: str = option("none", choices=IMAGE_MODES)
    """Camera frames in the question, for vision-language servers: ``none`` (text only),
    ``first_last`` (the reference state's frame and the latest) or ``all`` (the clip, at most
    ``max_images`` frames evenly spaced). Sent as base64 PNG ``image_url`` parts; turns on rendering."""
    max_images: int = option(8, ge=1)
    """With ``images: all``: most frames per question (the first and the latest always among them)."""
    price_prompt_per_1k: float = 0.0
    """Price per 1,000 prompt tokens, for ``cost_usd`` in the metrics (0: not counted)."""
    price_completion_per_1k: float = 0.0
    """Price per 1,000 completion tokens, for ``cost_usd``."""
    extra_body: dict[str, Any] = field(default_factory=dict)
    """Added to every request body (e.g. ``{"top_p": 1}``)."""

    @classmethod
    def from_dict(cls, where: str, options: dict[str, Any]) -> LLMOptions:
        """Validate ``options``; every error names the option, the value and what is valid."""
        if "api_key" in options:
            env = options.get("api_key_env", "OPENAI_API_KEY")
            raise ValueError(
                f"{where}.api_key: keys are never read from configs; set the {env} environment variable"
                " or point key_file at a file"
            )
        opts = parse_options(cls, options, where)
        if opts.samples > 1 and opts.temperature <= 0:
            raise ValueError(
                f"{where}.samples: {opts.samples} samples at temperature {opts.temperature} would all agree; "
                "set temperature > 0 (e.g. 0.7) or samples: 1"
            )
        return opts


def _urls(value: Any, path: str) -> str | list[str] | None:
    if value is None:
        return value
    urls = [value] if isinstance(value, str) else value
    if not isinstance(urls, list) or not urls or not all(isinstance(u, str) and u for u in urls):
        raise ValueError(f"{path}: expected a URL or a non-empty list of URLs, received {value!r}")
    for url in urls:
        if not url.startswith(("http://", "https://")):
            raise ValueError(
                f"{path}: expected an http:// or https:// URL such as http://127.0.0.1:8080/v1, received {url!r}"
            )
    return value if isinstance(value, str) else list(value)


def read_api_key(opts: LLMOptions) -> str | None:
    """The API key from the environment variable ``opts.api_key_env``, else from ``opts.key_file``."""
    key = os.environ.get(opts.api_key_env)
    if key:
        return key.strip()
    if opts.key_file:
        path = Path(opts.key_file).expanduser()
        if not path.is_file():
            raise ValueError(f"feedback.options.key_file: {str(path)!r} does not exist")
        return path.read_text(encoding="utf-8").strip() or None
    return None
