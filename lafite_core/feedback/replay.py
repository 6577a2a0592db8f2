"""The ``replay`` source: re-serve the verdicts recorded in a ``feedback.jsonl``.

A rerun with the same seed asks the same (env, step) questions, so a human or an expensive LLM
session can be replayed for free, for ablations. The replay asks only what the recording asked:
a query about an env the recorded teacher never answered (a person is shown env 0 only), or about
an env at a step where the recorded teacher answered about another one (``max_per_step``), is
not asked. A query the recording should have answered but did not (the rerun diverged) is
neutral, counted as ``replay_misses`` and reported when the run ends. A recording whose run was
interrupted and resumed (its ``code.json`` lists more than one attempt) can be matched only up
to the interruption (the resumed run started fresh episodes): the replay says so before training.

Options: ``path`` (a ``feedback.jsonl`` or the run directory holding it).
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.loop import read_jsonl
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.options import declare_options, option
from lafite_core.values import Query, Verdict

log = logging.getLogger("lafite.replay")


class ReplaySource(FeedbackSource):
    name = "replay"

    def __init__(self, path: str) -> None:
        p = Path(path).expanduser()
        if p.is_dir():
            p = p / "feedback.jsonl"
        if not p.is_file():
            raise ValueError(f"feedback.options.path: {str(p)!r} not found; give a feedback.jsonl or its run directory")
        self.path = p
        self.recorded: dict[tuple[int, int], dict[str, Any]] = {}
        for row in read_jsonl(p):
            self.recorded[(int(row["env"]), int(row["step"]))] = row
        self.envs = {env for env, _ in self.recorded}
        """The envs the recorded teacher answered about."""
        self.steps = {step for _, step in self.recorded}
        self.asked = 0
        self.misses = 0
        self._warn_if_resumed(p.parent)

    @staticmethod
    def _warn_if_resumed(run: Path) -> None:
        """Say before training when the recording cannot be matched to its end: its run was resumed."""
        try:
            attempts = len(json.loads((run / "code.json").read_text()).get("attempts", []))
        except (OSError, ValueError, AttributeError):
            return
        if attempts > 1:
            msg = (
                f"replay: {run} was interrupted and resumed ({attempts} attempts in its code.json); a resumed run "
                "starts fresh episodes, so a rerun asks its questions only up to the first interruption, and the "
                "recorded answers after it will be missed (counted as replay_misses)"
            )
            log.warning(msg)
            print(f"lafite: {msg}", file=sys.stderr)

    def judge(self, queries: list[Query]) -> list[Verdict | None]:
        out: list[Verdict | None] = []
        for q in queries:
            row = self.recorded.get((q.env_index, q.step))
            if row is None and (q.env_index not in self.envs or q.step in self.steps):
                out.append(None)  # the recorded teacher was not asked this (another env, or another env this step)
                continue
            self.asked += 1
            if row is None:
                self.misses += 1
                out.append(Verdict(0, source=self.name, error="no recorded verdict", info={"replay_misses": 1}))
                continue
            out.append(
                Verdict(
                    int(row["score"]),
                    text=row.get("response", ""),
                    source=f"replay:{row.get('source', '?')}",
                    latency_s=0.0,
                    info={"replayed_latency_s": row.get("latency_s", 0.0)},
                    advice=tuple(row["advice"]) if row.get("advice") is not None else None,  # type: ignore[arg-type]
                )
            )
        return out

    def close(self) -> None:
        if self.misses:
            msg = (
                f"replay: {self.misses} of {self.asked} queries had no recorded verdict in {self.path} "
                "(the rerun diverged from the recording: same seed, schedule and config?)"
            )
            log.warning(msg)
            print(f"lafite: {msg}", file=sys.stderr)


@dataclass(frozen=True)
class ReplayOptions:
    path: str = option()
    """A ``feedback.jsonl``, or the run directory that holds it."""


@declare_options(ReplayOptions)
def make_replay(task: TaskSpec, options: ReplayOptions, ctx: Any = None) -> ReplaySource:
    return ReplaySource(options.path)
