"""What every human teacher shares: options, keys, which queries a person is asked, and how an answer
(or its absence) becomes a verdict. ``keyboard_human`` (a terminal) and ``web_human`` (a browser)
both build on it, so a session's ``feedback.jsonl`` reads the same whichever was used and
``feedback.source: replay`` replays either; a third-party human teacher can use it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lafite_core.options import check_fields, option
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


def _envs(value: Any, path: str) -> list[int] | str | None:
    if value == "all":
        return value
    if value is not None and (
        not isinstance(value, list) or any(not isinstance(e, int) or isinstance(e, bool) or e < 0 for e in value)
    ):
        raise ValueError(f"{path}: expected env indices (integers >= 0) or 'all', received {value!r}")
    return value


class AllEnvs:
    """``envs: all``: a person may be asked about any env (with a feedback model choosing which)."""

    def __contains__(self, env: object) -> bool:
        return isinstance(env, int) and env >= 0


@dataclass(frozen=True)
class HumanOptions:
    """``feedback.options`` of a person at the keyboard (``keyboard_human``) or in a browser (``web_human``)."""

    keys: dict[str, str] | None = option(None, convert=_keys)
    """Key per action (``good``, ``bad``, ``skip``, ``pause``, ``quit``; one character each) over
    the defaults g, b, space, p, q."""
    timeout_s: float = option(30.0, ge=0)
    """Seconds to wait for an answer; then the query is neutral (0 waits forever)."""
    envs: list[int] | str | None = option(None, convert=_envs)
    """Which env indices may be asked about (default: only env 0; ``all``: any, e.g. where a
    feedback model chooses the questions)."""
    max_per_step: int = option(1, ge=1)
    """At most this many questions per step."""

    def __post_init__(self) -> None:
        check_fields(self, "feedback.options")


class PersonAsked:
    """What both human teachers keep of their :class:`HumanOptions`."""

    answer_seconds: tuple[float, float] | None = (3.0, 10.0)
    """A verdict, or a direction and a verdict: a few seconds (:attr:`FeedbackSource.answer_seconds`)."""

    def configure(self, options: HumanOptions, advise: bool = False) -> None:
        """Read ``options``; with ``advise`` (advice keys in use) a verdict key may not be one of them."""
        self.keys = key_map(options.keys)
        taken = sorted(set(self.keys.values()) & set(DIRECTION_KEYS)) if advise else []
        if taken:
            raise ValueError(
                f"feedback.options.keys: {taken} are advice keys when feedback.advice is on "
                f"({sorted(k for k in DIRECTION_KEYS if len(k) == 1)}); choose others for the verdicts"
            )
        self.timeout_s = float(options.timeout_s)
        self.envs: set[int] | AllEnvs = (
            AllEnvs() if options.envs == "all" else set(options.envs if isinstance(options.envs, list) else [0])
        )
        self.max_per_step = int(options.max_per_step)

    def questions(self, scheduled: int, num_envs: int, steps: int) -> int:
        return human_questions(self.envs, self.max_per_step, scheduled, num_envs, steps)


def human_questions(envs: set[int] | AllEnvs, max_per_step: int, scheduled: int, num_envs: int, steps: int) -> int:
    """The share of ``scheduled`` queries about the envs a person is shown, at most ``max_per_step``
    a step (assuming the schedule spreads its queries evenly over the envs).

    Example:
        >>> human_questions({0}, 1, scheduled=4992, num_envs=16, steps=1250)
        312
    """
    shown = num_envs if isinstance(envs, AllEnvs) else len([e for e in envs if 0 <= e < num_envs])
    return min(scheduled * shown // max(num_envs, 1), max_per_step * steps)


ANSWERS = ("good", "bad", "skip")
"""The actions that answer a question (``pause`` and ``quit`` do not)."""
SCORES = {"good": 1, "bad": -1, "skip": 0}
TEXTS = {"good": "good move", "bad": "bad move", "skip": "skip"}


def show_key(key: str) -> str:
    """How a key is named to a person (``"space"`` for ``" "``).

    Example:
        >>> show_key(" "), show_key("g")
        ('space', 'g')
    """
    return "space" if key == " " else key


def asked_indices(queries: list[Query], envs: set[int] | AllEnvs, max_per_step: int) -> list[int]:
    """Which of one step's queries a person is asked: those about ``envs``, at most ``max_per_step``."""
    return [i for i, q in enumerate(queries) if q.env_index in envs][:max_per_step]


DIRECTION_KEYS = {
    "up": (2, 1, "up"),
    "down": (2, -1, "down"),
    "right": (1, 1, "+y"),
    "left": (1, -1, "-y"),
    "n": (0, 1, "+x"),
    "f": (0, -1, "-x"),
    "c": (3, 1, "close"),
    "o": (3, -1, "open"),
}
"""Keys a person gives advice with (``feedback.advice``), as seen in robosuite's front view (the
camera faces the robot from in front of the table): the arrows move the gripper up, down and to
the viewer's left and right (the viewer's right is the robot's left, world +y); ``n`` brings it
nearer the viewer (world +x), ``f`` farther; ``c`` closes the fingers, ``o`` opens them. Each key
sets its axis (the last one pressed for an axis counts); the verdict key ends the question."""


def direction_legend() -> str:
    """The line that shows a person the advice keys."""
    return "advice (optional, before the verdict): [arrows] up/down/left/right  [n]earer [f]arther  [o]pen [c]lose"


def advice_of(pressed: dict[int, int]) -> tuple[int, int, int, int] | None:
    """The advice a person's direction keys gave (``None``: none pressed).

    Example:
        >>> advice_of({2: 1, 3: 1}), advice_of({})
        ((0, 0, 1, 1), None)
    """
    if not pressed:
        return None
    return tuple(pressed.get(i, 0) for i in range(4))  # type: ignore[return-value]


def answer_verdict(
    source: str,
    action: str,
    reaction_s: float,
    key: str,
    advice: tuple[int, int, int, int] | None = None,
    **info: object,
) -> Verdict:
    """The verdict for a person's answer (both human teachers record answers this way).

    Example:
        >>> v = answer_verdict("web_human", "bad", 1.23456, "b", via="click")
        >>> v.score, v.text, v.info
        (-1, 'bad move', {'reaction_s': 1.235, 'key': 'b', 'via': 'click'})
    """
    return Verdict(
        SCORES[action],
        text=TEXTS[action],
        source=source,
        latency_s=reaction_s,
        info={"reaction_s": round(reaction_s, 3), "key": key, **info},
        advice=advice,
    )


def timeout_verdict(source: str, timeout_s: float) -> Verdict:
    """No answer within ``timeout_s``: neutral, flagged ``info.timeout`` (summed into metrics)."""
    return Verdict(0, text="", source=source, latency_s=timeout_s, info={"timeout": 1})


def stopped_verdict(source: str, waited_s: float) -> Verdict:
    """The run was told to stop while the question was open (:func:`~lafite_core.feedback.sources.run_stopping`):
    neutral and unanswered like a timeout, flagged ``info.stopped`` too."""
    return Verdict(0, text="", source=source, latency_s=round(waited_s, 3), info={"timeout": 1, "stopped": 1})
