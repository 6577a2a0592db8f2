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
import secrets
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from lafite_core.feedback.human import ANSWERS
from lafite_core.feedback.sources import StopTraining, run_stopping
from lafite_web_human.http_api import LONG_POLL_S, MAX_BODY, Handler, Server

__all__ = [
    "CLOSE_GRACE_S",
    "HOST",
    "LONG_POLL_S",
    "MAX_BODY",
    "PAGE_SEEN_S",
    "Answer",
    "PageSession",
    "encode_png",
]

HOST = "127.0.0.1"
PAGE_SEEN_S = 5.0
"""A page that polled within this many seconds (or is polling now) counts as open."""
CLOSE_GRACE_S = 1.0
"""How long :meth:`PageSession.close` waits for an open page to hear that training ended."""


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
    advice: tuple[int, int, int, int] | None = None
    """The direction buttons pressed before it (``feedback.advice``), world axes."""


class PageSession:
    """The shared state between training (which asks) and the page (which answers), and its HTTP server.

    Args:
        port: TCP port on 127.0.0.1; 0 picks a free one (see :attr:`port`, :attr:`url`).
        keys: the key map (shown on the page and used by its key handler).
        timeout_s: seconds a question stays open (paused time not counted); 0: forever.
        fps: frames per second of the clip's animation on the page.
        task: ``{"name", "description"}`` shown at the top of the page.
        advise: show the advice buttons (``feedback.advice`` on); an answer may carry advice.

    Raises:
        ValueError: one line, when the port cannot be listened on (taken, or not allowed).
    """

    def __init__(
        self, port: int, keys: dict[str, str], timeout_s: float, fps: float, task: dict[str, str], advise: bool = False
    ) -> None:
        self.keys = dict(keys)
        self.advise = bool(advise)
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
        handler = type("Handler", (Handler,), {"session": self})
        try:
            self.httpd = Server((HOST, port), handler)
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
        """Open ``question`` on the page and wait for its answer; ``None`` when :attr:`timeout_s` ran out
        or the teacher was closed meanwhile.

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
                    if self.closed:  # the run is ending (a signal, an error): nobody can answer any more
                        return None
                    if self.answer is not None:
                        self.tally[self.answer.action] += 1
                        self.last = {"id": qid, "text": _outcome(self.answer.action)}
                        return self.answer
                    if run_stopping():  # a first SIGINT / SIGTERM: the run stops after this step
                        self.last = {"id": qid, "text": "the run is stopping: neutral"}
                        return None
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
    def restore_tally(self, tally: dict[str, Any]) -> None:
        """A resumed session's counts (from ``resume.pt``)."""
        with self.cond:
            self.tally.update({k: int(v) for k, v in tally.items() if k in self.tally})
            self.version += 1
            self.cond.notify_all()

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
            "advice": self.advise,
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
        advice = body.get("advice")
        if advice is not None and (
            not self.advise
            or not isinstance(advice, list)
            or len(advice) != 4
            or any(isinstance(v, bool) or v not in (-1, 0, 1) for v in advice)
        ):
            why = "this run takes no advice (feedback.advice is off)" if not self.advise else "expected 4 of -1, 0, 1"
            return 400, {"error": f"advice: {why} (dx, dy, dz, gripper), received {advice!r}"}
        advice = tuple(advice) if advice is not None and any(advice) else None
        with self.cond:
            if self.current is None or qid != self.current["id"]:
                open_id = None if self.current is None else self.current["id"]
                return 409, {"error": f"question {qid!r} is not open (the open question is {open_id!r})"}
            if self.answer is not None:
                return 409, {"error": f"question {qid} is already answered ({self.answer.action})"}
            if self.paused:
                return 409, {"error": "paused: resume before answering"}
            self.answer = Answer(str(action), self._active() - self.start_clock, str(via), advice)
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
