"""The keyboard teacher: one key per query (good / bad / skip), pause, quit, timeout."""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass
from typing import IO, Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.sources import FeedbackSource, StopTraining
from lafite_core.options import check_fields, declare_options, option
from lafite_core.values import Query, Verdict

DEFAULT_KEYS = {"good": "g", "bad": "b", "skip": " ", "pause": "p", "quit": "q"}


def key_map(keys: Any, path: str = "feedback.options.keys") -> dict[str, str]:
    """The full key map (``keys`` over :data:`DEFAULT_KEYS`), or a one-line ``ValueError``.

    Example:
        >>> key_map({"good": "1"})["good"], key_map(None)["skip"]
        ('1', ' ')
        >>> key_map({"good": "b"})
        Traceback (most recent call last):
        ...
        ValueError: feedback.options.keys: two actions share a key: {'good': 'b', 'bad': 'b', ...}
    """
    if keys is not None and not isinstance(keys, dict):
        raise ValueError(f"{path}: expected a mapping of action to key, received {keys!r}")
    merged = {**DEFAULT_KEYS, **(keys or {})}
    for action, key in merged.items():
        if action not in DEFAULT_KEYS:
            raise ValueError(f"{path}: unknown action {action!r}; valid are {sorted(DEFAULT_KEYS)}")
        if not isinstance(key, str) or len(key) != 1:
            raise ValueError(f"{path}.{action}: expected one character, received {key!r}")
    if len(set(merged.values())) != len(merged):
        raise ValueError(f"{path}: two actions share a key: {merged}")
    return merged


def _keys(value: Any, path: str) -> dict[str, str] | None:
    key_map(value, path)
    return value


def _envs(value: Any, path: str) -> list[int] | None:
    if value is not None and (
        not isinstance(value, list) or any(not isinstance(e, int) or isinstance(e, bool) or e < 0 for e in value)
    ):
        raise ValueError(f"{path}: expected env indices (integers >= 0), received {value!r}")
    return value


@dataclass(frozen=True)
class HumanOptions:
    """``feedback.options`` of a person at the keyboard (``keyboard_human``) or in a browser (``web_human``)."""

    keys: dict[str, str] | None = option(None, convert=_keys)
    """Key per action (``good``, ``bad``, ``skip``, ``pause``, ``quit``; one character each) over
    the defaults g, b, space, p, q."""
    timeout_s: float = option(30.0, ge=0)
    """Seconds to wait for an answer; then the query is neutral (0 waits forever)."""
    envs: list[int] | None = option(None, convert=_envs)
    """Which env indices may be asked about (default: only env 0)."""
    max_per_step: int = option(1, ge=1)
    """At most this many questions per step."""

    def __post_init__(self) -> None:
        check_fields(self, "feedback.options")


class PersonAsked:
    """What both human teachers keep of their :class:`HumanOptions`."""

    def configure(self, options: HumanOptions) -> None:
        self.keys = key_map(options.keys)
        self.timeout_s = float(options.timeout_s)
        self.envs = set(options.envs if options.envs is not None else [0])
        self.max_per_step = int(options.max_per_step)

    def questions(self, scheduled: int, num_envs: int, steps: int) -> int:
        return human_questions(self.envs, self.max_per_step, scheduled, num_envs, steps)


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
        asked = [i for i, q in enumerate(queries) if q.env_index in self.envs][: self.max_per_step]
        for i in asked:
            out[i] = self._ask(queries[i])
        return out

    def _ask(self, q: Query) -> Verdict:
        k = self.keys
        label = {k["good"]: "good", k["bad"]: "bad", k["skip"]: "skip"}
        t = self.tally
        self._say(
            f"\n--- {self.task.name} | env {q.env_index} | episode step {q.transition.after.step} "
            f"(run step {q.step + 1}) | "
            f"so far: {t['good']} good, {t['bad']} bad, {t['skip']} skipped, {t['timeout']} timed out ---\n"
            f"{q.scene_text}\n"
            f"[{k['good']}] good move  [{k['bad']}] bad move  [{_show(k['skip'])}] skip  "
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
                score = {"good": 1, "bad": -1, "skip": 0}[action]
                text = {"good": "good move", "bad": "bad move", "skip": "skip"}[action]
                self._say(f"-> {text}")
                return Verdict(
                    score,
                    text=text,
                    source=self.name,
                    latency_s=reaction,
                    info={"reaction_s": round(reaction, 3), "key": key},
                )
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
                f"key {key!r} ignored; use [{k['good']}] good, [{k['bad']}] bad, [{_show(k['skip'])}] skip, "
                f"[{k['pause']}] pause, [{k['quit']}] quit"
            )
        self.tally["timeout"] += 1
        self._say(f"-> no answer in {self.timeout_s:g} s: neutral")
        return Verdict(0, text="", source=self.name, latency_s=self.timeout_s, info={"timeout": 1})


def human_questions(envs: set[int], max_per_step: int, scheduled: int, num_envs: int, steps: int) -> int:
    """The share of ``scheduled`` queries about the envs a person is shown, at most ``max_per_step``
    a step (assuming the schedule spreads its queries evenly over the envs).

    Example:
        >>> human_questions({0}, 1, scheduled=4992, num_envs=16, steps=1250)
        312
    """
    shown = len([e for e in envs if 0 <= e < num_envs])
    return min(scheduled * shown // max(num_envs, 1), max_per_step * steps)


def _show(key: str) -> str:
    return "space" if key == " " else key


@declare_options(HumanOptions)
def make_source(task: TaskSpec, options: HumanOptions, ctx: Any = None) -> KeyboardTeacher:
    return KeyboardTeacher(task, options)
