"""The browser teacher: a local page shows each question's clip and scene text; good / bad / skip."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import IO, Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.human import (
    HumanOptions,
    PersonAsked,
    answer_verdict,
    asked_indices,
    stopped_verdict,
    timeout_verdict,
)
from lafite_core.feedback.sources import FeedbackSource, StopTraining, run_stopping
from lafite_core.options import declare_options, option
from lafite_core.values import Query, Verdict
from lafite_web_human.server import PageSession, encode_png

DEFAULT_PORT = 8765


@dataclass(frozen=True)
class WebOptions(HumanOptions):
    """``feedback.options`` of ``web_human``: :class:`HumanOptions` plus the page's port and clip speed."""

    port: int = option(DEFAULT_PORT, ge=0, le=65535)
    """TCP port on 127.0.0.1 (0: a free one; the URL is printed)."""
    fps: float = option(10.0, gt=0, le=60)
    """Frames per second of the clip's animation on the page."""


class WebTeacher(PersonAsked, FeedbackSource):
    """Asks a person in a browser about ``max_per_step`` of the scheduled queries of each step.

    The page at :attr:`url` (127.0.0.1 only) shows the clip of the motion since the reference
    state, the scene text an LLM would get and the running tally; the person answers with the
    buttons or the keys. Training waits for the answer, as with ``keyboard_human``. Queries
    about other envs are not asked (the feedback loop treats them as not queried).

    Args:
        task: the task being trained.
        options: :class:`WebOptions` (keys, timeout_s, envs, max_per_step, port, fps). The
            timeout does not count paused time; a closed page leaves the question open until
            then. Port 0 picks a free one (the URL is printed and in :attr:`url`).
        out: where the URL and timeouts are printed (default stderr).
        advise: show the advice buttons (``feedback.advice`` on): directions as seen in the clip
            (robosuite's front view: the viewer's right is the robot's left, world +y).
    """

    name = "web_human"
    wants_frames = True

    def __init__(
        self, task: TaskSpec, options: WebOptions | None = None, *, out: IO[str] | None = None, advise: bool = False
    ) -> None:
        self.task = task
        options = options or WebOptions()
        self.configure(options, advise)
        self.out = out or sys.stderr
        about = {"name": task.name, "description": task.description}
        self.session = PageSession(options.port, self.keys, self.timeout_s, options.fps, about, advise)
        self.url = self.session.url
        """The page's address, ``http://127.0.0.1:PORT/``."""
        self.port = self.session.port
        self._warned_no_page = False
        self._say(
            f"web_human: teach at {self.url} (open it in a browser on this machine; it listens on 127.0.0.1 only)"
        )

    @property
    def tally(self) -> dict[str, int]:
        """Answers so far: ``good``, ``bad``, ``skip``, ``timeout``."""
        return self.session.snapshot()["tally"]

    def state_dict(self) -> dict[str, Any]:
        """The tally, so that a resumed session goes on counting from where it stopped."""
        return {"tally": self.tally}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.session.restore_tally(state.get("tally", {}))

    def _say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def judge(self, queries: list[Query]) -> list[Verdict | None]:
        if self.session.quit:  # quit pressed between questions
            raise StopTraining("web_human: the teacher pressed quit")
        out: list[Verdict | None] = [None] * len(queries)
        asked = asked_indices(queries, self.envs, self.max_per_step)
        for n, i in enumerate(asked):
            out[i] = self._ask(queries[i], n, len(asked))
        return out

    def _ask(self, q: Query, n: int, of: int) -> Verdict:
        if run_stopping():  # the run ends after this step: the page is not shown a question it cannot answer
            return stopped_verdict(self.name, 0.0)
        frames = [encode_png(f) for f in q.transition.frames]
        h, w = (q.transition.frames[0].shape[:2]) if q.transition.frames else (0, 0)
        question = {
            "env": q.env_index,
            "step": q.step,
            "run_step": q.step + 1,
            "episode_step": q.transition.after.step,
            "phase": q.phase,
            "scene_text": q.scene_text,
            "width": int(w),
            "height": int(h),
            "index": n + 1,
            "of": of,
        }
        if self.session.page_open():
            self._warned_no_page = False
        elif not self._warned_no_page:
            self._warned_no_page = True
            wait = f"neutral after {self.timeout_s:g} s" if self.timeout_s else "it waits until you answer"
            self._say(f"web_human: a question is waiting and no page is open: open {self.url} ({wait})")
        asked_at = time.monotonic()
        try:
            answer = self.session.ask(question, frames)
        except StopTraining:
            self._say("web_human: quit: saving a checkpoint and stopping")
            raise
        if answer is None and run_stopping():
            self._say(f"web_human: env {q.env_index} run step {q.step + 1}: the run is stopping: neutral")
            return stopped_verdict(self.name, time.monotonic() - asked_at)
        if answer is None:
            self._say(f"web_human: env {q.env_index} run step {q.step + 1}: no answer in {self.timeout_s:g} s: neutral")
            return timeout_verdict(self.name, self.timeout_s)
        key = self.keys[answer.action]
        return answer_verdict(self.name, answer.action, answer.reaction_s, key, answer.advice, via=answer.via)

    def close(self) -> None:
        self.session.close()


@declare_options(WebOptions)
def make_source(task: TaskSpec, options: WebOptions, ctx: Any = None) -> WebTeacher:
    return WebTeacher(task, options, advise=bool(getattr(ctx, "advice", False)))
