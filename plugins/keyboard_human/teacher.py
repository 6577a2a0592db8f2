"""The keyboard teacher: one key per query (good / bad / skip), pause, quit, timeout."""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from typing import IO, Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.human import (
    HumanOptions,
    PersonAsked,
    answer_verdict,
    asked_indices,
    show_key,
    timeout_verdict,
)
from lafite_core.feedback.sources import FeedbackSource, StopTraining
from lafite_core.options import declare_options
from lafite_core.values import Query, Verdict


class KeyboardTeacher(PersonAsked, FeedbackSource):
    """Asks a person about ``max_per_step`` of the scheduled queries of each step.

    Queries about other envs are not asked (the feedback loop treats them as not queried).

    Args:
        task: the task being trained.
        options: :class:`HumanOptions` (keys, timeout_s, envs, max_per_step; default: the defaults).
        stdin: the terminal the keys come from (default ``sys.stdin``; must be a TTY).
        out: where questions and answers are printed (default stderr).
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
    ) -> None:
        self.task = task
        self.configure(options or HumanOptions())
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

    def state_dict(self) -> dict[str, Any]:
        """The tally, so that a resumed session goes on counting from where it stopped."""
        return {"tally": dict(self.tally)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.tally.update({k: int(v) for k, v in state.get("tally", {}).items() if k in self.tally})

    def _say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def _read_key(self, timeout: float | None) -> str | None:
        old = termios.tcgetattr(self.fd)
        try:
            tty.setcbreak(self.fd)
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                return None
            ch = os.read(self.fd, 1)
            if not ch:
                raise StopTraining("keyboard_human: the terminal closed")
            return ch.decode(errors="replace")
        finally:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, old)

    def judge(self, queries: list[Query]) -> list[Verdict | None]:
        out: list[Verdict | None] = [None] * len(queries)
        asked = asked_indices(queries, self.envs, self.max_per_step)
        for i in asked:
            out[i] = self._ask(queries[i])
        return out

    def _ask(self, q: Query) -> Verdict:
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
            f"[{k['good']}] good move  [{k['bad']}] bad move  [{show_key(k['skip'])}] skip  "
            f"[{k['pause']}] pause  [{k['quit']}] quit"
            + (f"  (neutral after {self.timeout_s:g} s)" if self.timeout_s else "")
        )
        t0 = time.perf_counter()
        paused = 0.0
        while True:
            remaining = None
            if self.timeout_s:
                remaining = self.timeout_s - (time.perf_counter() - t0 - paused)
                if remaining <= 0:
                    break
            key = self._read_key(remaining)
            if key is None:
                break
            if key in label:
                action = label[key]
                reaction = time.perf_counter() - t0 - paused
                self.tally[action] += 1
                verdict = answer_verdict(self.name, action, reaction, key)
                self._say(f"-> {verdict.text}")
                return verdict
            if key == k["quit"]:
                self._say("-> quit: saving a checkpoint and stopping")
                raise StopTraining("keyboard_human: the teacher pressed quit")
            if key == k["pause"]:
                p0 = time.perf_counter()
                self._say(f"paused; press [{k['pause']}] to resume")
                while self._read_key(None) != k["pause"]:
                    pass
                paused += time.perf_counter() - p0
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
    return KeyboardTeacher(task, options)
