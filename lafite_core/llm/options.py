"""``feedback.options`` of an LLM teacher: :class:`LLMOptions`, validated, and the API key.

Every error names the option, the value and what is valid, e.g.

    >>> LLMOptions.from_dict("feedback.options", {"tools": "sometimes"})
    Traceback (most recent call last):
    ...
    ValueError: feedback.options.tools: expected one of ['native', 'text', 'none'], received 'sometimes'
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

IMAGE_MODES = ("none", "first_last", "all")


@dataclass
class LLMOptions:
    """``feedback.options`` of an LLM source (validated; unknown keys are errors)."""

    model: str = "judge"
    base_url: str | list[str] | None = None
    """Server URL up to ``/v1``; default from ``OPENAI_BASE_URL``, else the backend's default. A list
    spreads the queries over several servers (least outstanding requests first; a failing one is
    left out for ``breaker_cooldown_s``)."""
    api_key_env: str = "OPENAI_API_KEY"
    """Environment variable that holds the API key (keys never go into configs)."""
    key_file: str | None = None
    """File whose content is the API key (used when the environment variable is unset)."""
    temperature: float = 0.0
    max_tokens: int = 48
    concurrency: int = 16
    timeout_s: float = 30.0
    retries: int = 3
    backoff_s: float = 0.5
    max_backoff_s: float = 8.0
    breaker_failures: int = 8
    """Consecutive failed queries that open the circuit breaker."""
    breaker_cooldown_s: float = 15.0
    cache: bool = True
    """Reuse responses to identical requests (only at temperature 0)."""
    cache_size: int = 4096
    """Most responses the cache keeps (the least recently used go first); it is saved in ``resume.pt``."""
    tools: str = "text"
    """``native`` (OpenAI tool calls), ``text`` (the model writes ``distance(a, b)``) or ``none``."""
    max_tool_rounds: int = 2
    constrain: str = "none"
    """Force the final answer: ``none``, ``grammar`` (llama.cpp), ``structured_outputs`` (vLLM)."""
    samples: int = 1
    """Self-consistency: answers drawn per query (needs ``temperature`` > 0); the majority verdict wins."""
    min_agreement: float = 0.5
    """With ``samples`` > 1: abstain (0) unless this fraction of the samples agree on the winning sign."""
    verdict: str = "text"
    """How the answer becomes a verdict: ``text`` (``parse_verdict`` on the reply) or ``logprobs``
    (P(good move) vs P(bad move) at the answer's first distinguishing token)."""
    min_margin: float = 0.2
    """With ``verdict: logprobs``: abstain (0) unless P(good) and P(bad) differ by more than this."""
    top_logprobs: int = 20
    """With ``verdict: logprobs``: alternatives the server returns per token (1-20)."""
    examples: int = 0
    """Worked examples in the static prompt: scripted transitions judged by the rule oracle, drawn
    once per run (:mod:`lafite_core.llm.examples`); 0: none."""
    examples_file: str | None = None
    """Your own examples instead: a YAML list of ``{scene, answer, reason}`` (the first ``examples``
    of them when ``examples`` > 0)."""
    images: str = "none"
    """Camera frames in the question, for vision-language servers: ``none`` (text only),
    ``first_last`` (the reference state's frame and the latest) or ``all`` (the clip, at most
    ``max_images`` frames evenly spaced). Sent as base64 PNG ``image_url`` parts; turns on rendering."""
    max_images: int = 8
    """With ``images: all``: most frames per question (the first and the latest always among them)."""
    price_prompt_per_1k: float = 0.0
    price_completion_per_1k: float = 0.0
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
        valid = {f.name: f for f in fields(cls)}
        defaults = cls()
        kwargs: dict[str, Any] = {}
        for key, value in options.items():
            if key == "base_url" and isinstance(value, list):
                if not value or not all(isinstance(u, str) and u for u in value):
                    raise ValueError(
                        f"{where}.base_url: expected a URL or a non-empty list of URLs, received {value!r}"
                    )
                kwargs[key] = list(value)
                continue
            if key not in valid:
                raise ValueError(f"{where}: unknown option {key!r}; valid options are {sorted(valid)}")
            want = type(getattr(defaults, key))
            if key in ("base_url", "key_file", "examples_file"):
                want = str
            ok = isinstance(value, want) and not (isinstance(value, bool) and want is not bool)
            if want is float and isinstance(value, int) and not isinstance(value, bool):
                value, ok = float(value), True
            if value is None and key in ("base_url", "key_file", "examples_file"):
                ok = True
            if not ok:
                raise ValueError(f"{where}.{key}: expected {want.__name__}, received {value!r}")
            kwargs[key] = value
        opts = cls(**kwargs)
        choices = {
            "tools": ("native", "text", "none"),
            "constrain": ("none", "grammar", "structured_outputs"),
            "verdict": ("text", "logprobs"),
            "images": IMAGE_MODES,
        }
        for key, allowed in choices.items():
            if getattr(opts, key) not in allowed:
                raise ValueError(f"{where}.{key}: expected one of {list(allowed)}, received {getattr(opts, key)!r}")
        for key in ("concurrency", "max_tokens", "cache_size", "samples", "max_images"):
            if getattr(opts, key) < 1:
                raise ValueError(f"{where}.{key}: must be >= 1, received {getattr(opts, key)!r}")
        for key in ("timeout_s", "retries", "max_tool_rounds", "backoff_s", "breaker_failures", "examples"):
            if getattr(opts, key) < 0:
                raise ValueError(f"{where}.{key}: must be >= 0, received {getattr(opts, key)!r}")
        if opts.samples > 1 and opts.temperature <= 0:
            raise ValueError(
                f"{where}.samples: {opts.samples} samples at temperature {opts.temperature} would all agree; "
                "set temperature > 0 (e.g. 0.7) or samples: 1"
            )
        for key in ("min_agreement", "min_margin"):
            if not 0 <= getattr(opts, key) <= 1:
                raise ValueError(f"{where}.{key}: must be in [0, 1], received {getattr(opts, key)!r}")
        if not 1 <= opts.top_logprobs <= 20:
            raise ValueError(f"{where}.top_logprobs: must be in [1, 20], received {opts.top_logprobs!r}")
        return opts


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
