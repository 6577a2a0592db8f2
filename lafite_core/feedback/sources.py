"""What a teacher is: a :class:`FeedbackSource` judges a batch of queries."""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from lafite_core.values import Query, Verdict


@dataclass
class SourceContext:
    """What a source factory gets besides the task and its options.

    Attributes:
        tools: the registered tools by name (``register_tools``).
        parse_verdict: the ``parse_verdict`` hook as a function of the reply text.
        prompts: ``feedback.prompts`` (``{observer: path, evaluator: path}``), possibly empty.
        run_dir: the run directory, when there is one.
        sources: every registered source factory by name (to build sources out of sources).
        describe: the ``describe_scene`` hook as ``describe(task, transition) -> text``.
        seed: the run's ``train.seed`` (for anything a source draws once per run).
        advice: whether the run uses corrective advice (``feedback.advice`` is not ``off``): a
            teacher that can advise puts it in its verdicts (:attr:`Verdict.advice`).
        parse_advice: the ``parse_advice`` hook as a function of the reply text.
    """

    tools: dict[str, Any] = field(default_factory=dict)
    parse_verdict: Callable[[str], Verdict] | None = None
    prompts: dict[str, str] = field(default_factory=dict)
    run_dir: str | None = None
    sources: dict[str, Callable[..., Any]] = field(default_factory=dict)
    describe: Callable[[Any, Any], str] | None = None
    seed: int = 0
    advice: bool = False
    parse_advice: Callable[[str], Any] | None = None


class MissingExtra(ImportError):
    """A plugin's optional dependency is not installed; the message names the pip command."""

    def __init__(self, plugin: str, package: str, extra: str) -> None:
        self.plugin, self.package, self.extra = plugin, package, extra
        super().__init__(f'{plugin} needs {package}: pip install "lafite[{extra}]"')


class StopTraining(Exception):
    """Raised by a source to end training cleanly (checkpoint, flushed logs), e.g. a person pressing quit."""


_STOPPING = threading.Event()


def run_stopping() -> bool:
    """Whether this process's run was told to stop (a first SIGINT / SIGTERM: it stops after the
    current step). A teacher that waits for a person polls it and ends the open question neutral
    (:func:`~lafite_core.feedback.human.stopped_verdict`), so the stop waits for no answer or timeout."""
    return _STOPPING.is_set()


def set_run_stopping(stopping: bool) -> None:
    """Set or clear :func:`run_stopping` (``lafite train``'s signal handler does)."""
    if stopping:
        _STOPPING.set()
    else:
        _STOPPING.clear()


class TeacherUnavailable(RuntimeError):
    """Raised by :meth:`FeedbackSource.check`: the teacher cannot answer. The message is one line
    naming what was tried (URL, model) and how to fix it."""


class FeedbackSource(ABC):
    """A teacher. Subclasses implement :meth:`judge`; ``name`` is recorded with every verdict.

    ``judge`` receives all queries of one step at once (so that an LLM backend can send them
    concurrently) and returns one :class:`Verdict` per query, in order, or ``None`` for a query it
    chose not to ask (a person shown one env per step): that one is neither counted nor logged and
    scores 0. It should not raise for a failed answer: return ``Verdict(0, error=...)`` instead.
    The feedback loop also catches exceptions and turns them into neutral, counted errors.
    """

    name: str = "source"
    wants_frames: bool = False
    """Set to ``True`` by a teacher that looks at the robot (a person in a browser, a
    vision-language model): training then renders every env's camera (``env.render``, default
    ``frontview`` at 128 x 128) and each query's :attr:`Transition.frames` holds the clip of the
    motion. Rendering costs time, so text-only teachers leave it ``False``."""
    owns_terminal: bool = False
    """Set to ``True`` by a teacher that talks to a person in this terminal (``keyboard_human``):
    ``lafite train`` then draws no progress bar over its questions (the teacher shows the progress)."""
    answer_seconds: tuple[float, float] | None = None
    """About how long one answer takes, fast and slow (a person: a few seconds), set by a teacher
    whose answers cost someone's time: ``lafite train`` then says before training about how long
    the questions will take. ``None`` (an LLM, the oracle): not said."""
    planned_questions: int | None = None
    """About how many questions this run will ask (set by ``lafite train`` before the first query,
    when the schedule can say; a person's screen shows "question n of about N")."""

    @abstractmethod
    def judge(self, queries: list[Query]) -> Sequence[Verdict | None]: ...

    def check(self, probe: Query) -> None:
        """Called once before training (unless ``feedback.check: false``) with a made-up query.

        Raise :class:`TeacherUnavailable` when the teacher cannot answer it (a server that is
        not there, a model it does not serve, an answer that does not parse), so that a run
        never silently trains without its teacher. The default accepts every teacher.
        """

    def questions(self, scheduled: int, num_envs: int, steps: int) -> int:
        """How many of the ``scheduled`` queries of a run (``steps`` vector steps of ``num_envs``
        envs) this teacher answers; said before training starts. A person shown one env per step
        answers fewer; the default answers all."""
        return scheduled

    def close(self) -> None:
        """Release servers, files or terminals. Called once at the end of training."""

    def state_dict(self) -> dict[str, Any]:
        """State to carry across ``lafite train --resume`` (RNG, budgets, caches); picklable."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (called before the first query of a resumed run)."""


def check_options(where: str, options: dict[str, Any], valid: dict[str, type | tuple[type, ...]]) -> None:
    """Check an undeclared option dict: each key must be in ``valid`` with a value of its type(s).

    A shorthand for small option sets; :func:`lafite_core.options.declare_options` declares
    options with defaults, bounds and docs (shown by ``lafite plugins --json``). Both use the
    same validator and fail with one line naming the option, the value and what is valid.

    Example:
        >>> check_options("feedback.options", {"near": "x"}, {"near": float})
        Traceback (most recent call last):
        ...
        ValueError: feedback.options.near: expected float, received 'x'
    """
    from lafite_core.options import OPTIONS, check_value

    for key, value in options.items():
        if key not in valid:
            raise ValueError(OPTIONS.unknown.format(where=where, key=key, valid=sorted(valid)))
        check_value(f"{where}.{key}", value, valid[key])
