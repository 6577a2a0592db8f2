"""The ``text_rules`` judge behind an OpenAI-compatible Chat Completions server on loopback.

It answers each question from its scene text alone (the last user message), as a model that
follows the evaluator prompt literally would: "good move (...)", "bad move (...)" or
"cannot tell (...)". With it, ``llm_openai`` (prompt assembly, HTTP, retries, parsing, cache,
concurrency) trains with a competent judge instead of a small model at chance. A fixed
``latency`` per request stands in for a real model's (requests are served concurrently).

    python -m lafite_rule_oracle.text_server --task lift --port 8080 --latency 0.05
    lafite train configs/lift_openai.yaml --set feedback.options.base_url=http://127.0.0.1:8080/v1

Example:
    >>> import httpx
    >>> with TextJudgeServer("lift") as url:
    ...     httpx.get(url + "/models").json()["data"][0]["id"]
    'judge'
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.plugins import get_task
from lafite_rule_oracle.text_judge import answer


def question_text(messages: list[dict[str, Any]]) -> str:
    """The scene text of a chat: the last user message (its text parts, for multimodal content)."""
    for m in reversed(messages):
        if m.get("role") == "user":
            content = m.get("content") or ""
            if isinstance(content, list):
                return "\n".join(p.get("text", "") for p in content if isinstance(p, dict))
            return str(content)
    return ""


class TextJudgeServer:
    """A loopback server (``with`` gives its base URL, ``.../v1``) answering by the task's rules.

    Args:
        task: a task name or :class:`~lafite_core.envs.tasks.TaskSpec` (with the rules to judge by).
        models: the model names it serves (``/v1/models``); a request for another is a 404.
        latency_s: seconds each answer waits before it is sent.
        port: 0 picks a free one.
    """

    def __init__(
        self, task: str | TaskSpec, models: tuple[str, ...] = ("judge",), latency_s: float = 0.0, port: int = 0
    ) -> None:
        self.task = get_task(task) if isinstance(task, str) else task
        self.models, self.latency_s = tuple(models), float(latency_s)
        self.requests = 0
        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), self._handler())
        self.httpd.daemon_threads = True
        self.base_url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def reply(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        """The HTTP status and JSON of one ``/v1/chat/completions`` request."""
        model = body.get("model")
        if model not in self.models:
            return 404, {"error": {"message": f"model {model!r} not served; served: {list(self.models)}"}}
        messages = body.get("messages")
        if not isinstance(messages, list):
            return 400, {"error": {"message": "messages: expected a list"}}
        self.requests += 1
        time.sleep(self.latency_s)
        text = answer(self.task, question_text(messages))
        prompt_chars = sum(len(json.dumps(m.get("content", ""))) for m in messages)
        return 200, {
            "id": f"textjudge-{self.requests}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": model,
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": prompt_chars // 4, "completion_tokens": len(text) // 4 + 1},
        }

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def _send(self, status: int, data: dict[str, Any]) -> None:
                raw = json.dumps(data).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(raw)))
                self.end_headers()
                self.wfile.write(raw)

            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                if self.path.rstrip("/") == "/v1/models":
                    self._send(200, {"object": "list", "data": [{"id": m, "object": "model"} for m in server.models]})
                else:
                    self._send(404, {"error": {"message": f"no route {self.path}"}})

            def do_POST(self) -> None:  # noqa: N802
                length = int(self.headers.get("Content-Length") or 0)
                try:
                    body = json.loads(self.rfile.read(length) or b"{}")
                except json.JSONDecodeError as exc:
                    self._send(400, {"error": {"message": f"body is not JSON: {exc}"}})
                    return
                if self.path.rstrip("/") != "/v1/chat/completions":
                    self._send(404, {"error": {"message": f"no route {self.path}"}})
                    return
                self._send(*server.reply(body if isinstance(body, dict) else {}))

            def log_message(self, format: str, *args: Any) -> None:  # quiet: training prints its own progress
                pass

        return Handler

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self) -> str:
        return self.base_url

    def __exit__(self, *exc: Any) -> None:
        self.close()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m lafite_rule_oracle.text_server", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="lift", help="the task whose rules judge (default lift)")
    p.add_argument("--rules", default="{}", help="rule thresholds over the task's, as JSON: '{\"move\": 0.02}'")
    p.add_argument("--model", action="append", help="a model name to serve (repeatable; default judge)")
    p.add_argument("--latency", type=float, default=0.0, help="seconds each answer waits (default 0)")
    p.add_argument("--port", type=int, default=8080)
    a = p.parse_args(argv)
    try:
        task = get_task(a.task).with_rules(json.loads(a.rules))
    except (ValueError, json.JSONDecodeError) as exc:
        raise SystemExit(f"text_server: {exc}") from None
    server = TextJudgeServer(task, tuple(a.model or ["judge"]), a.latency, a.port)
    print(f"text_rules judge for {task.name} at {server.base_url} (models {list(server.models)})", flush=True)
    try:
        server.thread.join()
    except KeyboardInterrupt:
        server.close()


if __name__ == "__main__":
    main()
