"""The vLLM teacher: LLMTeacher + vLLM's structured outputs + an optional managed server."""

from __future__ import annotations

import os
import sys
from typing import Any

from lafite_core.feedback.sources import check_options
from lafite_core.llm import LLMTeacher, ServerProcess, free_port, make_llm_teacher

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
        if not isinstance(serve, dict):
            raise ValueError(f"feedback.options.serve: expected a mapping with model/args, received {serve!r}")
        check_options("feedback.options.serve", serve, {"model": str, "args": list, "startup_timeout_s": float})
        if "model" not in serve:
            raise ValueError("feedback.options.serve.model: required (a model name or a local path)")
        log_path = os.path.join(ctx.run_dir, "vllm_server.log") if getattr(ctx, "run_dir", None) else None
        server = VLLMServer(
            serve["model"],
            [str(a) for a in serve.get("args", [])],
            float(serve.get("startup_timeout_s", 300)),
            log_path,
        )
        options.setdefault("base_url", server.base_url)
        options.setdefault("model", serve["model"])
    teacher = make_llm_teacher(
        VLLMTeacher, "llm_vllm", DEFAULT_BASE_URL, task, options, ctx, constrain="structured_outputs"
    )
    assert isinstance(teacher, VLLMTeacher)
    teacher.server = server
    return teacher
