"""The keyboard teacher: one key per query (good / bad / skip), pause, quit, timeout."""

from __future__ import annotations

import contextlib
import errno
import os
import select
import sys
import termios
import time
import tty
from typing import IO, Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.human import (
    DIRECTION_KEYS,
    HumanOptions,
    PersonAsked,
    advice_of,
    answer_verdict,
    asked_indices,
    direction_legend,
    show_key,
    stopped_verdict,
    timeout_verdict,
)
from lafite_core.feedback.sources import FeedbackSource, StopTraining, run_stopping
from lafite_core.options import declare_options
from lafite_core.values import Query, Verdict

ARROWS = {b"A": "up", b"B": "down", b"C": "right", b"D": "left"}
"""The final bytes of the arrow keys' escape sequences: ``ESC [ A`` (or ``ESC O A`` in a terminal's
application cursor mode); any other sequence (Ctrl+arrow ``ESC [ 1 ; 5 A``, F5, Delete) is read whole
and ignored."""
ESCAPE_WAIT_S = 0.05
"""How long the rest of an escape sequence may take to arrive after its ESC."""
POLL_S = 0.2
"""How often a wait for a key checks whether the run is stopping."""


class KeyboardTeacher(PersonAsked, FeedbackSource):
    """Asks a person about ``max_per_step`` of the scheduled queries of each step.

    Queries about other envs are not asked (the feedback loop treats them as not queried).

    Args:
        task: the task being trained.
        options: :class:`HumanOptions` (keys, timeout_s, envs, max_per_step; default: the defaults).
        stdin: the terminal the keys come from (default ``sys.stdin``; must be a TTY).
        out: where questions and answers are printed (default stderr).
        advise: take advice keys before the verdict (``feedback.advice`` on:
            :data:`~lafite_core.feedback.human.DIRECTION_KEYS`; arrow keys read as their escape sequences).
    """

    name = "keyboard_human"
    owns_terminal = True

    def __init__(
        self,
        task: TaskSpec,
        options: HumanOptions | None = None,
        *,
        stdin: IO[str] | None = None,
        out: IO[str] | None = None,
        advise: bool = False,
    ) -> None:
        self.task = task
        self.configure(options or HumanOptions(), advise)
        self.stdin = stdin or sys.stdin
        self.out = out or sys.stderr
        try:
            fd = self.stdin.fileno()
        except (AttributeError, ValueError, OSError):
            fd = -1
        if fd < 0 or not os.isatty(fd):
            raise ValueError(
                "feedback.source: keyboard_human needs an interactive terminal on stdin (none here: stdin is "
                "not a TTY, e.g. in CI); run `lafite train` from a terminal, or replay a recorded session "
                "with feedback.source=replay"
            )
        self.fd = fd
        self.tally = {"good": 0, "bad": 0, "skip": 0, "timeout": 0}
        self.advise = advise
        self._pending: bytes | None = None  # a byte read ahead (after a broken UTF-8 sequence)

    def state_dict(self) -> dict[str, Any]:
        """The tally, so that a resumed session goes on counting from where it stopped."""
        return {"tally": dict(self.tally)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.tally.update({k: int(v) for k, v in state.get("tally", {}).items() if k in self.tally})

    def _say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    @contextlib.contextmanager
    def _keys(self) -> Any:
        """The terminal in cbreak mode for one question: keys typed before it was shown are dropped
        (``TCSAFLUSH``), keys that arrive together are all read, and the terminal's own mode comes
        back however the question ends. A terminal that hung up stops training (resumably)."""
        try:
            old = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd, termios.TCSAFLUSH)
        except termios.error as exc:
            raise StopTraining(f"keyboard_human: the terminal is gone ({exc})") from None
        self._pending = None  # dropped with the rest of what was typed before
        try:
            yield
        finally:
            with contextlib.suppress(termios.error):  # a terminal that hung up has no mode to restore
                termios.tcsetattr(self.fd, termios.TCSADRAIN, old)

    def _byte(self, timeout: float | None) -> bytes | None:
        """One byte; ``None`` at ``timeout`` or once the run is stopping (polled every ``POLL_S``)."""
        if self._pending is not None:
            ch, self._pending = self._pending, None
            return ch
        end = None if timeout is None else time.monotonic() + timeout
        while not select.select(
            [self.fd], [], [], POLL_S if end is None else max(0, min(POLL_S, end - time.monotonic()))
        )[0]:
            if run_stopping() or (end is not None and time.monotonic() >= end):
                return None
        try:
            ch = os.read(self.fd, 1)
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            ch = b""  # EIO: the terminal hung up
        if not ch:
            raise StopTraining("keyboard_human: the terminal closed")
        return ch

    def _read_key(self, timeout: float | None) -> str | None:
        """One key (inside :meth:`_keys`): a character, an arrow's name, or ``"escape"``; ``None`` at timeout."""
        ch = self._byte(timeout)
        if ch is None:
            return None
        if ch != b"\x1b":
            # a non-ASCII key (e.g. "ü" as a verdict key) arrives as its 2-4 UTF-8 bytes in one burst
            first = ch[0]
            size = 2 if 0xC0 <= first < 0xE0 else 3 if 0xE0 <= first < 0xF0 else 4 if 0xF0 <= first < 0xF8 else 1
            while len(ch) < size and (b := self._byte(ESCAPE_WAIT_S)) is not None:
                if not 0x80 <= b[0] <= 0xBF:  # not a continuation byte: the next key's, kept for the next read
                    self._pending = b
                    break
                ch += b
            return ch.decode(errors="replace")
        lead = self._byte(ESCAPE_WAIT_S)  # an arrow arrives as ESC [ A..D (or ESC O A..D) in one burst
        if lead not in (b"[", b"O"):
            return "escape"
        seq = b""
        while len(seq) < 16 and (b := self._byte(ESCAPE_WAIT_S)) is not None:
            seq += b
            if 0x40 <= b[0] <= 0x7E:  # the sequence's final byte
                break
        return ARROWS.get(seq, "escape")

    def judge(self, queries: list[Query]) -> list[Verdict | None]:
        out: list[Verdict | None] = [None] * len(queries)
        asked = asked_indices(queries, self.envs, self.max_per_step)
        for i in asked:
            out[i] = self._ask(queries[i])
        return out

    def _ask(self, q: Query) -> Verdict:
        if run_stopping():  # the run ends after this step: not a question the person could answer
            return stopped_verdict(self.name, 0.0)
        k = self.keys
        label = {k["good"]: "good", k["bad"]: "bad", k["skip"]: "skip"}
        t = self.tally
        n = sum(t.values()) + 1
        of = f" of about {self.planned_questions:,}" if self.planned_questions else ""
        self._say(
            f"\n--- {self.task.name} | question {n}{of} | env {q.env_index} | episode step {q.transition.after.step} "
            f"(run step {q.step + 1}) | "
            f"so far: {t['good']} good, {t['bad']} bad, {t['skip']} skipped, {t['timeout']} timed out ---\n"
            f"{q.scene_text}\n"
            + (direction_legend() + "\n" if self.advise else "")
            + f"[{k['good']}] good move  [{k['bad']}] bad move  [{show_key(k['skip'])}] skip  "
            f"[{k['pause']}] pause  [{k['quit']}] quit"
            + (f"  (neutral after {self.timeout_s:g} s)" if self.timeout_s else "")
        )
        with self._keys():
            return self._answer(q, label)

    def _answer(self, q: Query, label: dict[str, str]) -> Verdict:
        """Read keys until the verdict (or the timeout, a quit)."""
        k = self.keys
        t0 = time.perf_counter()
        paused = 0.0
        pressed: dict[int, int] = {}
        while True:
            remaining = None
            if self.timeout_s:
                remaining = self.timeout_s - (time.perf_counter() - t0 - paused)
                if remaining <= 0:
                    break
            key = self._read_key(remaining)
            if key is None and run_stopping():
                self._say("-> the run is stopping: no answer, neutral")
                return stopped_verdict(self.name, time.perf_counter() - t0 - paused)
            if key is None:
                break
            if key in label:
                action = label[key]
                reaction = time.perf_counter() - t0 - paused
                self.tally[action] += 1
                verdict = answer_verdict(self.name, action, reaction, key, advice_of(pressed))
                said = f" (advice {verdict.advice})" if verdict.advice is not None else ""
                self._say(f"-> {verdict.text}{said}")
                return verdict
            if self.advise and key in DIRECTION_KEYS:
                axis, sign, name = DIRECTION_KEYS[key]
                pressed[axis] = sign
                self._say(f"   advice: {name}")
                continue
            if key == k["quit"]:
                self._say("-> quit: saving a checkpoint and stopping")
                raise StopTraining("keyboard_human: the teacher pressed quit")
            if key == k["pause"]:
                p0 = time.perf_counter()
                self._say(f"paused; press [{k['pause']}] to resume")
                while self._read_key(None) not in (k["pause"], None):  # None: the run is stopping
                    pass
                paused += time.perf_counter() - p0
                if not run_stopping():
                    self._say("resumed")
                continue
            self._say(
                f"key {key!r} ignored; use [{k['good']}] good, [{k['bad']}] bad, [{show_key(k['skip'])}] skip, "
                f"[{k['pause']}] pause, [{k['quit']}] quit"
            )
        self.tally["timeout"] += 1
        self._say(f"-> no answer in {self.timeout_s:g} s: neutral")
        return timeout_verdict(self.name, self.timeout_s)


@declare_options(HumanOptions)
def make_source(task: TaskSpec, options: HumanOptions, ctx: Any = None) -> KeyboardTeacher:
    return KeyboardTeacher(task, options, advise=bool(getattr(ctx, "advice", False)))
