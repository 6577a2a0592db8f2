"""The vLLM teacher: LLMTeacher + vLLM's structured outputs + an optional managed server."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from typing import Any

import httpx

from lafite_core.llm import LLMTeacher, make_llm_teacher
from lafite_core.sources import check_options

DEFAULT_BASE_URL = "http://127.0.0.1:8000/v1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class VLLMServer:
    """``python -m vllm.entrypoints.openai.api_server`` as a child process, stopped by :meth:`stop`."""

    def __init__(self, model: str, args: list[str], startup_timeout_s: float, log_path: str | None) -> None:
        self.port = _free_port()
        cmd = [
            sys.executable,
            "-m",
            "vllm.entrypoints.openai.api_server",
            "--model",
            model,
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--enable-prefix-caching",
            *args,
        ]
        self.log = open(log_path, "ab") if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT)
        self.base_url = f"http://127.0.0.1:{self.port}/v1"
        deadline = time.monotonic() + startup_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"vllm server exited with code {self.proc.returncode}; see {log_path or 'its output'}"
                )
            try:
                if httpx.get(f"http://127.0.0.1:{self.port}/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(1)
        self.stop()
        raise RuntimeError(f"vllm server not healthy after {startup_timeout_s} s; see {log_path or 'its output'}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if self.log is not subprocess.DEVNULL:
            self.log.close()  # type: ignore[union-attr]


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
