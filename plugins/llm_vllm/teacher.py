"""The vLLM teacher: LLMTeacher + vLLM's structured outputs + an optional managed server."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Any

from lafite_core.llm import LLMTeacher, ServerProcess, free_port, make_llm_teacher
from lafite_core.llm.options import LLMOptions
from lafite_core.options import option, parse_options

DEFAULT_BASE_URL = "http://127.0.0.1:8000/v1"


class VLLMServer(ServerProcess):
    """``python -m vllm.entrypoints.openai.api_server`` as a child process, ready once ``/health``
    answers; stopped by :meth:`stop`."""

    def __init__(self, model: str, args: list[str], startup_timeout_s: float, log_path: str | None) -> None:
        port = free_port()
        cmd = [
            sys.executable,
            "-m",
            "vllm.entrypoints.openai.api_server",
            "--model",
            model,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--enable-prefix-caching",
            *args,
        ]
        super().__init__(
            cmd,
            port,
            name="vllm server",
            ready_path="/health",
            startup_timeout_s=startup_timeout_s,
            poll_s=1.0,
            log_path=log_path,
            stop_timeout_s=30.0,
        )


@dataclass(frozen=True)
class ServeOptions:
    """``feedback.options.serve``: the vLLM server ``llm_vllm`` starts itself."""

    model: str = option()
    """A model name or a local path (``vllm serve MODEL``)."""
    args: list[Any] = option(default_factory=list)
    """More ``vllm serve`` arguments, e.g. ``[--max-model-len, 2048]``."""
    startup_timeout_s: float = option(300.0, gt=0)
    """Seconds to wait for ``/health``."""


@dataclass
class VLLMOptions(LLMOptions):
    """``feedback.options`` of ``llm_vllm``: every :class:`LLMOptions` key, plus ``serve``."""

    constrain: str = option("structured_outputs", choices=("none", "grammar", "structured_outputs"))
    """As :class:`LLMOptions`' ``constrain``, with vLLM's default: its ``structured_outputs`` force the
    answer to "good move" / "bad move" (``make_source`` passes it unless the config sets another)."""
    serve: ServeOptions | None = None
    """Start a vLLM server for the run (``None``: use the one at ``base_url``)."""


class VLLMTeacher(LLMTeacher):
    """An :class:`LLMTeacher` whose final answer vLLM constrains to "good move" / "bad move"."""

    server: VLLMServer | None = None

    def close(self) -> None:
        super().close()
        if self.server is not None:
            self.server.stop()
            self.server = None


def make_source(task: Any, options: dict[str, Any], ctx: Any = None) -> VLLMTeacher:
    """Options: every :class:`lafite_core.llm.LLMOptions` key, plus ``serve`` to start a server:
    ``{model: NAME_OR_PATH, args: [...], startup_timeout_s: 300}``.
    """
    options = dict(options)
    serve = options.pop("serve", None)
    server = None
    if serve is not None:
        serve = parse_options(ServeOptions, serve, "feedback.options.serve")
        # a bad option fails now, not after the minutes a vLLM server takes to start
        LLMOptions.from_dict("feedback.options", {"base_url": "http://127.0.0.1/v1", "model": serve.model, **options})
        log_path = os.path.join(ctx.run_dir, "vllm_server.log") if getattr(ctx, "run_dir", None) else None
        server = VLLMServer(
            serve.model,
            [str(a) for a in serve.args],
            serve.startup_timeout_s,
            log_path,
        )
        options.setdefault("base_url", server.base_url)
        options.setdefault("model", serve.model)
    try:
        teacher = make_llm_teacher(
            VLLMTeacher, "llm_vllm", DEFAULT_BASE_URL, task, options, ctx, constrain="structured_outputs"
        )
    except BaseException:  # a bad option: the server started for the run must not outlive it
        if server is not None:
            server.stop()
        raise
    assert isinstance(teacher, VLLMTeacher)
    teacher.server = server
    return teacher


make_source.options = VLLMOptions  # type: ignore[attr-defined]  # declared options, for `lafite plugins --json`
