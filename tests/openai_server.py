"""A loopback OpenAI Chat Completions server whose behaviour each test scripts.

It really speaks HTTP and the protocol; ``behaviours`` is a queue of what to do with the next
requests (the ``default`` applies when it is empty):

- ``("reply", text)``: a normal completion with usage counts
- ``("status", code, headers[, body])``: an error status (e.g. 500, or 429 with Retry-After)
- ``("hang", seconds)``: sleep before replying (past the client's timeout)
- ``("malformed",)``: HTTP 200 with a body that is not JSON
- ``("empty",)``: HTTP 200 with ``"choices": []``
- ``("tool", name, arguments)``: a native tool call (``arguments`` as given: JSON text, or an object)
- ``("json", obj)``: HTTP 200 with ``obj`` as the whole body (replies of shapes a server might send)
- ``("logprobs", text, [(token, logprob, {alternative: logprob, ...}), ...])``: a completion whose
  ``choices[0].logprobs`` is in the Chat Completions format
- ``("raw_logprobs", text, obj)``: a completion whose ``choices[0].logprobs`` is ``obj`` as given

With ``text_only=True`` a request with image parts gets HTTP 400, as vLLM answers for a model
that is not multimodal.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


class FakeOpenAI:
    def __init__(
        self,
        default: tuple = ("reply", "good move"),
        port: int = 0,
        models: list[str] | None = None,
        supports_n: bool = False,
        text_only: bool = False,
    ) -> None:
        self.default = default
        self.text_only = text_only
        self.supports_n = supports_n
        """Answer ``n`` > 1 with ``n`` choices (the next ``n`` behaviours); else ``n`` is ignored (some servers)."""
        self.models = models
        """``GET /models`` lists these ids; ``None``: the route does not exist (404), as on some servers."""
        self.behaviours: deque[tuple] = deque()
        self.requests: list[dict[str, Any]] = []
        self.headers: list[dict[str, str]] = []
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                if outer.models is None or not self.path.endswith("/models"):
                    return self._send(404, b'{"error": {"message": "not found"}}')
                data = {"object": "list", "data": [{"id": m, "object": "model"} for m in outer.models]}
                self._send(200, json.dumps(data).encode())

            def do_POST(self) -> None:
                length = int(self.headers.get("content-length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                with outer.lock:
                    outer.requests.append(body)
                    outer.headers.append(dict(self.headers))
                    images = any(
                        isinstance(m.get("content"), list) and any(p.get("type") == "image_url" for p in m["content"])
                        for m in body.get("messages", [])
                    )
                    if outer.text_only and images:
                        msg = {"error": {"message": f"{body.get('model')} is not a multimodal model", "code": 400}}
                        return self._send(400, json.dumps(msg).encode())
                    b = outer.behaviours.popleft() if outer.behaviours else outer.default
                    if outer.supports_n and int(body.get("n") or 1) > 1 and b[0] == "reply":
                        texts = [b[1]] + [
                            (outer.behaviours.popleft() if outer.behaviours else outer.default)[1]
                            for _ in range(int(body["n"]) - 1)
                        ]
                        choices = [
                            {"index": i, "message": {"role": "assistant", "content": t}, "finish_reason": "stop"}
                            for i, t in enumerate(texts)
                        ]
                        usage = {"prompt_tokens": 100, "completion_tokens": 2 * len(texts)}
                        return self._send(200, json.dumps({"choices": choices, "usage": usage}).encode())
                kind = b[0]
                if kind == "hang":
                    time.sleep(b[1])
                    b = ("reply", "good move")
                    kind = "reply"
                if kind == "status":
                    self.send_response(b[1])
                    for k, v in (b[2] if len(b) > 2 else {}).items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(b[3].encode() if len(b) > 3 else b'{"error": {"message": "scripted failure"}}')
                    return
                if kind == "malformed":
                    return self._send(200, b"{not json")
                if kind == "empty":
                    return self._send(200, json.dumps({"choices": []}).encode())
                if kind == "json":
                    return self._send(200, json.dumps(b[1]).encode())
                if kind == "tool":
                    message = {
                        "role": "assistant",
                        "content": None,
                        "tool_calls": [
                            {"id": "call_1", "type": "function", "function": {"name": b[1], "arguments": b[2]}}
                        ],
                    }
                else:
                    message = {"role": "assistant", "content": b[1]}
                choice: dict[str, Any] = {"index": 0, "message": message, "finish_reason": "stop"}
                if kind == "raw_logprobs":  # whatever object the test gives, as a server might send it
                    choice["logprobs"] = b[2]
                if kind == "logprobs":
                    choice["logprobs"] = {
                        "content": [
                            {
                                "token": tok,
                                "logprob": lp,
                                "top_logprobs": [{"token": t, "logprob": v} for t, v in alts.items()],
                            }
                            for tok, lp, alts in b[2]
                        ]
                    }
                data = {
                    "id": "x",
                    "object": "chat.completion",
                    "model": body.get("model"),
                    "choices": [choice],
                    "usage": {"prompt_tokens": 100, "completion_tokens": 2, "total_tokens": 102},
                }
                self._send(200, json.dumps(data).encode())

            def _send(self, code: int, payload: bytes) -> None:
                self.send_response(code)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        self.base_url = f"http://127.0.0.1:{self.port}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
