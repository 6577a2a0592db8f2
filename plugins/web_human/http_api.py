"""The HTTP side of the page's server (:mod:`lafite_web_human.server`): the request handler and its checks.

:class:`Handler` serves the page, the long-polled state, the clip's frames and the ``POST``
API; each request is answered from its :class:`~lafite_web_human.server.PageSession`. It refuses
a ``Host`` that is not loopback and a ``POST`` body that is not ``application/json``.
"""

from __future__ import annotations

import json
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

if TYPE_CHECKING:
    from lafite_web_human.server import PageSession

LONG_POLL_S = 20.0
"""How long ``GET /api/state`` waits for a change before it answers anyway."""
MAX_BODY = 16_384


def loopback_host(host: str) -> bool:
    """Whether a request's ``Host`` names this machine's loopback (any port: an SSH tunnel may change it).

    Example:
        >>> [loopback_host(h) for h in ("127.0.0.1:8765", "localhost:9000", "[::1]:80", "evil.example:8765", "")]
        [True, True, True, False, False]
    """
    name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
    return name.lower() in ("127.0.0.1", "localhost", "[::1]")


class Server(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:
        if isinstance(sys.exc_info()[1], ConnectionError):  # a page closed mid-request
            return
        super().handle_error(request, client_address)


class Handler(BaseHTTPRequestHandler):
    session: PageSession
    server_version = "lafite-web-human"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        pass

    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "private, max-age=3600, immutable" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: dict[str, Any]) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _host_ok(self) -> bool:
        host = self.headers.get("Host", "")
        if loopback_host(host):
            return True
        self._json(403, {"error": f"Host {host!r} refused: this server answers only at {self.session.url}"})
        return False

    def do_GET(self) -> None:  # noqa: N802 - the base class's name
        if not self._host_ok():
            return
        url = urlsplit(self.path)
        parts = url.path.strip("/").split("/")
        if url.path in ("/", "/index.html"):
            self._send(200, self.session.page, "text/html; charset=utf-8")
        elif url.path == "/api/state":
            since = parse_qs(url.query).get("since", ["-1"])[0]
            try:
                v = int(since)
            except ValueError:
                self._json(400, {"error": f"since: expected an integer version, received {since!r}"})
                return
            self._json(200, self.session.wait_state(v, LONG_POLL_S))
        elif len(parts) == 5 and parts[:2] == ["api", "frame"] and parts[4].endswith(".png"):
            try:
                png = self.session.frame(parts[2], int(parts[3]), int(parts[4][:-4]))
            except ValueError:
                png = None
            if png is None:
                self._json(404, {"error": f"{url.path}: no such frame (an earlier question or run?)"})
            else:
                self._send(200, png, "image/png", cache=True)
        else:
            self._json(404, {"error": f"{url.path}: not found; the page is at {self.session.url}"})

    def do_POST(self) -> None:  # noqa: N802 - the base class's name
        if not self._host_ok():
            return
        ctype = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            self._json(415, {"error": f"Content-Type: expected application/json, received {ctype!r}"})
            return
        given = self.headers.get("Content-Length")
        try:
            length = int(given or 0)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY:
            self._json(413, {"error": f"Content-Length: expected 0 to {MAX_BODY} bytes, received {given!r}"})
            return
        try:
            body = json.loads(self.rfile.read(length) or b"{}")
        except (ValueError, RecursionError) as exc:  # (JSONDecodeError, a bad encoding; nesting too deep)
            self._json(400, {"error": f"body: expected JSON, received invalid JSON ({type(exc).__name__}: {exc})"})
            return
        if not isinstance(body, dict):
            self._json(400, {"error": f"body: expected a JSON object, received {type(body).__name__}"})
            return
        routes = {
            "/api/answer": self.session.post_answer,
            "/api/pause": self.session.post_pause,
            "/api/quit": self.session.post_quit,
        }
        path = urlsplit(self.path).path
        if path not in routes:
            self._json(404, {"error": f"{path}: not found; POST to one of {sorted(routes)}"})
            return
        status, obj = routes[path](body)
        self._json(status, obj)
