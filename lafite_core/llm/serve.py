"""A local OpenAI-compatible server as a child process: started on a free loopback port, polled
until it is ready, stopped at the end. ``llm_openai``'s llama.cpp server and ``llm_vllm``'s managed
vLLM server are both one of these.

Example:
    >>> import sys
    >>> port = free_port()
    >>> ServerProcess([sys.executable, "-c", "raise SystemExit(3)"], port, name="demo server")
    Traceback (most recent call last):
    ...
    RuntimeError: demo server exited with code 3
"""

from __future__ import annotations

import socket
import subprocess
import time
from typing import IO, Any


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """``cmd`` as a child process serving on ``port``; ready once ``GET ready_path`` answers 200.

    A context manager whose value is :attr:`base_url` (``http://127.0.0.1:PORT/v1``).

    Args:
        cmd: the command line; it must make the server listen on 127.0.0.1:``port``.
        port: the port (e.g. :func:`free_port`).
        name: how errors name the server (``"llama.cpp server"``).
        ready_path: polled until it answers 200 (``/v1/models``; vLLM's ``/health``).
        startup_timeout_s: how long it may take to become ready; then it is stopped and this raises.
        poll_s: seconds between polls (each poll waits at most twice that, at least 1 s).
        log_path: the file its stdout and stderr are appended to; ``None``: discarded.
        stop_timeout_s: how long :meth:`stop` waits after SIGTERM before it kills the process.

    Raises:
        RuntimeError: when the process exits before it is ready, or is not ready in time.
    """

    def __init__(
        self,
        cmd: list[str],
        port: int,
        *,
        name: str,
        ready_path: str = "/v1/models",
        startup_timeout_s: float = 60.0,
        poll_s: float = 0.3,
        log_path: str | None = None,
        stop_timeout_s: float = 20.0,
    ) -> None:
        self.port = port
        self.name = name
        self.log_path = log_path
        self.stop_timeout_s = stop_timeout_s
        self.base_url = f"http://127.0.0.1:{port}/v1"
        self.ready_url = f"http://127.0.0.1:{port}{ready_path}"
        self._log: IO[bytes] | None = open(log_path, "ab") if log_path else None
        out: Any = self._log if self._log is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if self._log else out)
        self._wait_ready(startup_timeout_s, poll_s)

    def _wait_ready(self, timeout_s: float, poll_s: float) -> None:
        import httpx

        see = f"; see {self.log_path}" if self.log_path else ""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self.stop()
                raise RuntimeError(f"{self.name} exited with code {self.proc.returncode}{see}")
            try:
                if httpx.get(self.ready_url, timeout=max(1.0, 2 * poll_s)).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(poll_s)
        self.stop()
        raise RuntimeError(f"{self.name} not ready after {timeout_s} s (GET {self.ready_url}){see}")

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after ``stop_timeout_s``; closes the log. Safe to call twice."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> str:
        return self.base_url

    def __exit__(self, *exc: object) -> None:
        self.stop()
