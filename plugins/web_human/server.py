"""The page's server: one open question at a time, a small JSON API, the clip's frames as PNG.

No web framework: a :class:`http.server.ThreadingHTTPServer` bound to 127.0.0.1, and a
page (``page.html``) that long-polls ``GET /api/state``. The API:

- ``GET /``: the page;
- ``GET /api/state?since=V``: the state as JSON, once its ``version`` is not ``V`` (or after 20 s);
- ``GET /api/frame/TOKEN/ID/I.png``: frame ``I`` of question ``ID``'s clip;
- ``POST /api/answer {"id": ID, "action": "good" | "bad" | "skip", "via": "click" | "key"}``;
- ``POST /api/pause {"paused": true | false}`` (no ``paused``: toggle) stops or restarts the clock;
- ``POST /api/quit {}``: stop training (at once when a question is open, else at the next one).

Requests whose ``Host`` is not this server's loopback address are refused (a web page elsewhere
cannot reach the API through DNS rebinding), and ``POST`` bodies must be ``application/json``
(a cross-site form cannot send that without a preflight the server never grants).
"""

from __future__ import annotations

import errno
import io
import json
import secrets
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

from lafite_core.feedback.sources import StopTraining
from lafite_web_human.common import ANSWERS

HOST = "127.0.0.1"
LONG_POLL_S = 20.0
"""How long ``GET /api/state`` waits for a change before it answers anyway."""
PAGE_SEEN_S = 5.0
"""A page that polled within this many seconds (or is polling now) counts as open."""
CLOSE_GRACE_S = 1.0
"""How long :meth:`PageSession.close` waits for an open page to hear that training ended."""
MAX_BODY = 16_384


def encode_png(frame: Any) -> bytes:
    """An ``H x W x 3`` uint8 image as PNG bytes (lossless; Pillow, a core dependency).

    Example:
        >>> png = encode_png(np.zeros((2, 3, 3), dtype=np.uint8))
        >>> png[:8], png[16:24]
        (b'\\x89PNG\\r\\n\\x1a\\n', b'\\x00\\x00\\x00\\x03\\x00\\x00\\x00\\x02')
    """
    from PIL import Image

    a = np.asarray(frame)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"frame: expected an H x W x 3 image, received an array of shape {a.shape}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a, dtype=np.uint8)).save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


@dataclass(frozen=True)
class Answer:
    """A person's answer to one question: ``action`` (good, bad, skip), reaction time without pauses."""

    action: str
    reaction_s: float
    via: str


class PageSession:
    """The shared state between training (which asks) and the page (which answers), and its HTTP server.

    Args:
        port: TCP port on 127.0.0.1; 0 picks a free one (see :attr:`port`, :attr:`url`).
        keys: the key map (shown on the page and used by its key handler).
        timeout_s: seconds a question stays open (paused time not counted); 0: forever.
        fps: frames per second of the clip's animation on the page.
        task: ``{"name", "description"}`` shown at the top of the page.

    Raises:
        ValueError: one line, when the port cannot be listened on (taken, or not allowed).
    """

    def __init__(self, port: int, keys: dict[str, str], timeout_s: float, fps: float, task: dict[str, str]) -> None:
        self.keys = dict(keys)
        self.timeout_s = float(timeout_s)
        self.fps = float(fps)
        self.task = dict(task)
        self.token = secrets.token_hex(4)
        """Names this session in frame URLs, so a browser never shows a cached frame of an earlier run."""
        self.cond = threading.Condition()
        self.version = 0
        self.qid = 0
        self.current: dict[str, Any] | None = None
        self.answer: Answer | None = None
        self.frames: dict[int, list[bytes]] = {}
        self.paused = False
        self.paused_total = 0.0
        self.paused_since = 0.0
        self.quit = False
        self.closed = False
        self.closed_seen = False
        self.tally = {"good": 0, "bad": 0, "skip": 0, "timeout": 0}
        self.last: dict[str, Any] | None = None
        self.polls = 0
        self.last_poll = float("-inf")
        self.start_clock = 0.0
        self.page = resources.files("lafite_web_human").joinpath("page.html").read_bytes()
        handler = type("Handler", (_Handler,), {"session": self})
        try:
            self.httpd = _Server((HOST, port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ValueError(
                    f"feedback.options.port: {HOST}:{port} is already in use (another web_human run or another "
                    f"server); stop it, or choose another port: --set feedback.options.port={port + 1 if port else 0} "
                    "(0 picks a free one)"
                ) from None
            raise ValueError(
                f"feedback.options.port: cannot listen on {HOST}:{port} ({exc.strerror or exc}); "
                "choose a port from 1024 to 65535, or 0 for a free one"
            ) from None
        self.port = int(self.httpd.server_address[1])
        self.url = f"http://{HOST}:{self.port}/"
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="web_human", daemon=True)
        self.thread.start()

    # ---- the clock: seconds not paused ----
    def _active(self) -> float:
        now = time.perf_counter()
        return now - self.paused_total - (now - self.paused_since if self.paused else 0.0)

    def _changed(self) -> None:
        self.version += 1
        self.cond.notify_all()

    def page_open(self) -> bool:
        """Whether a page is polling now or polled within :data:`PAGE_SEEN_S` seconds."""
        with self.cond:
            return self._page_open()

    def _page_open(self) -> bool:
        return self.polls > 0 or time.monotonic() - self.last_poll < PAGE_SEEN_S

    # ---- training's side ----
    def ask(self, question: dict[str, Any], frames: Sequence[bytes]) -> Answer | None:
        """Open ``question`` on the page and wait for its answer; ``None`` when :attr:`timeout_s` ran out.

        The tally and the page's last outcome are updated here. Raises :class:`StopTraining` when
        the page asks to quit (before or while the question is open).
        """
        with self.cond:
            if self.quit:
                raise StopTraining("web_human: the teacher pressed quit")
            self.qid += 1
            qid = self.qid
            self.frames = {k: v for k, v in self.frames.items() if k == qid - 1}  # the last clip may still be loading
            self.frames[qid] = list(frames)
            self.current = {**question, "id": qid, "frames": len(frames)}
            self.answer = None
            self.start_clock = self._active()
            self._changed()
            try:
                while True:
                    if self.quit:
                        self.last = {"id": qid, "text": "quit: saving a checkpoint and stopping"}
                        raise StopTraining("web_human: the teacher pressed quit")
                    if self.answer is not None:
                        self.tally[self.answer.action] += 1
                        self.last = {"id": qid, "text": _outcome(self.answer.action)}
                        return self.answer
                    if self.paused and not self._page_open():
                        self._set_paused(False)  # the page that paused is gone: do not wait for it forever
                    wait = 1.0
                    if self.timeout_s and not self.paused:
                        left = self.timeout_s - (self._active() - self.start_clock)
                        if left <= 0:
                            self.tally["timeout"] += 1
                            self.last = {"id": qid, "text": f"no answer in {self.timeout_s:g} s: neutral"}
                            return None
                        wait = min(wait, left)
                    self.cond.wait(wait)
            finally:
                self.current = None
                self._changed()

    def close(self) -> None:
        """Tell the page that training ended, then stop the server."""
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self._changed()
            # a page polling now (or between two polls) hears it before the server goes
            deadline = time.monotonic() + CLOSE_GRACE_S
            while not self.closed_seen and (self.polls > 0 or time.monotonic() - self.last_poll < 0.5):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.cond.wait(left)
        self.httpd.shutdown()
        self.httpd.server_close()

    # ---- the page's side ----
    def snapshot(self) -> dict[str, Any]:
        with self.cond:
            return self._snapshot()

    def _snapshot(self) -> dict[str, Any]:
        q = None
        if self.current is not None:
            q = dict(self.current)
            q["answered"] = self.answer is not None
            q["remaining_s"] = (
                round(max(0.0, self.timeout_s - (self._active() - self.start_clock)), 3) if self.timeout_s else None
            )
        return {
            "version": self.version,
            "token": self.token,
            "task": self.task,
            "keys": self.keys,
            "fps": self.fps,
            "timeout_s": self.timeout_s,
            "paused": self.paused,
            "quitting": self.quit,
            "closed": self.closed,
            "tally": dict(self.tally),
            "last": self.last,
            "query": q,
        }

    def wait_state(self, since: int, max_wait: float) -> dict[str, Any]:
        with self.cond:
            self.polls += 1
            try:
                deadline = time.monotonic() + max_wait
                while self.version == since and not self.closed:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self.cond.wait(left)
                snap = self._snapshot()
                if self.closed:
                    self.closed_seen = True
                    self.cond.notify_all()
                return snap
            finally:
                self.polls -= 1
                self.last_poll = time.monotonic()

    def frame(self, token: str, qid: int, index: int) -> bytes | None:
        with self.cond:
            clip = self.frames.get(qid) if token == self.token else None
            return clip[index] if clip is not None and 0 <= index < len(clip) else None

    def post_answer(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        action, via, qid = body.get("action"), body.get("via", "click"), body.get("id")
        if action not in ANSWERS:
            return 400, {"error": f"action: expected one of {list(ANSWERS)}, received {action!r}"}
        if via not in ("click", "key"):
            return 400, {"error": f"via: expected 'click' or 'key', received {via!r}"}
        with self.cond:
            if self.current is None or qid != self.current["id"]:
                open_id = None if self.current is None else self.current["id"]
                return 409, {"error": f"question {qid!r} is not open (the open question is {open_id!r})"}
            if self.answer is not None:
                return 409, {"error": f"question {qid} is already answered ({self.answer.action})"}
            if self.paused:
                return 409, {"error": "paused: resume before answering"}
            self.answer = Answer(str(action), self._active() - self.start_clock, str(via))
            self._changed()
            return 200, {"ok": True, "id": qid, "action": action}

    def post_pause(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        want = body.get("paused")
        if want is not None and not isinstance(want, bool):
            return 400, {"error": f"paused: expected true or false, received {want!r}"}
        with self.cond:
            self._set_paused(not self.paused if want is None else want)
            return 200, {"ok": True, "paused": self.paused}

    def _set_paused(self, paused: bool) -> None:
        if paused == self.paused:
            return
        now = time.perf_counter()
        if paused:
            self.paused_since = now
        else:
            self.paused_total += now - self.paused_since
        self.paused = paused
        self._changed()

    def post_quit(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        with self.cond:
            self.quit = True
            self._changed()
            return 200, {"ok": True, "at_once": self.current is not None}


def _outcome(action: str) -> str:
    return {"good": "good move", "bad": "bad move", "skip": "skipped"}[action]


def _loopback_host(host: str) -> bool:
    """Whether a request's ``Host`` names this machine's loopback (any port: an SSH tunnel may change it).

    Example:
        >>> [_loopback_host(h) for h in ("127.0.0.1:8765", "localhost:9000", "[::1]:80", "evil.example:8765", "")]
        [True, True, True, False, False]
    """
    name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
    return name.lower() in ("127.0.0.1", "localhost", "[::1]")


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:
        if isinstance(sys.exc_info()[1], ConnectionError):  # a page closed mid-request
            return
        super().handle_error(request, client_address)


class _Handler(BaseHTTPRequestHandler):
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
        if _loopback_host(host):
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
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY:
            self._json(413, {"error": f"Content-Length: expected 0 to {MAX_BODY} bytes"})
            return
        try:
            body = json.loads(self.rfile.read(length) or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            self._json(400, {"error": f"body: expected JSON, received invalid JSON ({exc})"})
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
