"""What a run says about its teacher's questions: about how many it will be asked before training
(a person's time), and on ``--resume`` how many it answered before the interruption. The numbers
also go to ``source.planned_questions``, which a person's screen shows ("question n of about N")."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from lafite_core.config import Config
from lafite_core.feedback.sources import FeedbackSource


def _expected_queries(cfg: Config, scheduler: Any, steps: int) -> int | None:
    """What the schedule says it will ask (a plugin's scheduler may not say: ``None``)."""
    return getattr(scheduler, "expected_queries", lambda *a: None)(cfg.env.num_envs, steps, cfg.env.horizon)


def _planned(
    cfg: Config, source: FeedbackSource, scheduler: Any, steps: int, model: Any
) -> tuple[int | None, int | None]:
    """The queries the schedule makes (capped by the feedback model's budget) and the questions the
    teacher answers of them (``None`` where the schedule cannot say); the latter goes to
    ``source.planned_questions``."""
    expected = _expected_queries(cfg, scheduler, steps)
    if model is not None:
        expected = model.options.budget if expected is None else min(expected, model.options.budget)
    asked = source.questions(expected, cfg.env.num_envs, steps) if expected is not None else None
    source.planned_questions = asked
    return expected, asked


def say_answered(
    cfg: Config, out: Path, source: FeedbackSource, scheduler: Any, steps: int, model: Any, say: bool
) -> None:
    """On ``--resume``: the questions answered before the interruption and about how many are left."""
    from lafite_core.feedback.loop import read_jsonl

    records = read_jsonl(out / "feedback.jsonl") if (out / "feedback.jsonl").is_file() else []
    done = len(records)
    unanswered = sum(1 for r in records if (r.get("info") or {}).get("timeout"))  # timed out, or the run stopping
    _, total = _planned(cfg, source, scheduler, steps, model)
    left = f"; about {max(0, total - done):,} of {total:,} to go" if total is not None else ""
    if say:
        print(
            f"lafite: {cfg.feedback.source} was asked {done:,} questions before the interruption "
            f"({done - unanswered:,} answered){left}",
            file=sys.stderr,
        )


def say_questions(
    cfg: Config, source: FeedbackSource, scheduler: Any, steps: int, model: Any = None, say: bool = True
) -> None:
    """Before training: about how many questions the teacher will be asked (a person's time); the
    number goes to ``source.planned_questions`` (a person's screen shows it), said when ``say``."""
    if model is not None and say:
        from lafite_core.feedback.asking import say_model

        say_model(model, _expected_queries(cfg, scheduler, steps))
    expected, asked = _planned(cfg, source, scheduler, steps, model)
    if expected is None or asked is None:
        return
    sched = ", ".join(f"{k}={v}" for k, v in cfg.feedback.schedule.items() if k != "name")
    line = f"lafite: {cfg.feedback.source} will be asked about {asked:,} questions ({cfg.feedback.schedule['name']}"
    line += f"{' ' + sched if sched else ''} over {steps:,} steps of {cfg.env.num_envs} envs"
    line += f"; it answers about {asked:,} of {expected:,} scheduled)" if asked != expected else ")"
    if cfg.feedback.asynchronous:
        line += "; at most that many: asked asynchronously, an env waiting for its answer is not asked again"
    if say:
        print(line, file=sys.stderr)
        say_time(cfg, source, asked)


def _span(fast: float, slow: float) -> str:
    """``"10-33 min"``, ``"30-100 s"`` or ``"45 s-2 min"``."""
    if slow < 90:
        return f"{fast:.0f}-{slow:.0f} s"
    return f"{fast / 60:.0f}-{slow / 60:.0f} min" if fast >= 90 else f"{fast:.0f} s-{slow / 60:.0f} min"


def say_time(cfg: Config, source: FeedbackSource, asked: int) -> None:
    """About how long a person spends on ``asked`` answers (:attr:`FeedbackSource.answer_seconds`)."""
    seconds = getattr(source, "answer_seconds", None)
    if not seconds or not asked:
        return
    fast, slow = seconds
    print(
        f"lafite: at {fast:g}-{slow:g} s an answer that is about {_span(asked * fast, asked * slow)} "
        f"of answering for {cfg.feedback.source}, spread over the run (training goes on between the questions)",
        file=sys.stderr,
    )
