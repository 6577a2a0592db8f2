"""``feedback.model``'s keys that say which questions the teacher gets (:class:`AskOptions`), apart
from the model's own; :func:`split_model` parses a ``feedback.model`` spec into the two."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from lafite_core.options import check_fields, option, parse_options

PROFILES = ("constant", "decreasing", "increasing")
CHOICES = ("disagreement", "least_confident", "random")
BALANCES = ("none", "phase")


def _paths(value: Any, path: str) -> tuple[str, ...]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not all(isinstance(v, str) for v in items):
        raise ValueError(f"{path}: expected a path or a list of paths (feedback.jsonl or run dirs), received {value!r}")
    return tuple(items)


@dataclass(frozen=True)
class AskOptions:
    """``feedback.model``'s keys that say which questions the teacher gets (the rest are the model's own)."""

    budget: int = option(ge=0)
    """Questions the teacher is asked over the whole run (all envs together)."""
    name: str = "ensemble"
    """A registered feedback model (``lafite plugins``)."""
    profile: str = option("constant", choices=PROFILES)
    """Their rate over training (as the ``budget`` schedule's)."""
    choose: str = option("disagreement", choices=CHOICES)
    """Which of the queries that exist now go to the teacher: where the members disagree most
    (the variance of their probabilities), where the prediction is least confident, or at random
    (the control arm)."""
    random_share: float = option(0.0, ge=0, le=1)
    """The share of the questions chosen at random instead of by ``choose`` (drawn per round of
    questions, after the warm-up): disagreement passes over the common motions (a grasp, a lift
    that solves the task) for the rare hard ones, and a random share keeps them coming. ``0``:
    none, and no draw is made."""
    balance: str = option("none", choices=BALANCES)
    """``phase``: among the queries that exist now, those of the task phase with the fewest answers
    so far go first (then by ``choose``), so the first motions of a phase the policy just reached
    are answered, not only more of the phase it has long been in."""
    confidence: float = option(0.5, ge=0, le=1)
    """The model's verdict is neutral when its top probability is below this."""
    agree: bool = True
    """... or when a member of the ensemble would give another verdict (few answers: an
    overconfident fit far from them is where members part)."""
    warmup: int = option(50, ge=0)
    """Answers chosen at random before the model answers anything."""
    retrain_every: int = option(20, ge=1)
    """Retrain after this many new answers ..."""
    retrain_growth: float = option(0.1, ge=0)
    """... or this fraction of the answers so far, whichever is more."""
    window: int = option(200, ge=1)
    """Recent answers the prequential accuracy in ``metrics.csv`` is taken over."""
    init_from: tuple[str, ...] = option(default_factory=tuple, convert=_paths)
    """Runs (or their ``feedback.jsonl``) whose recorded answers the model starts from."""

    def __post_init__(self) -> None:
        check_fields(self, "feedback.model")


ASK_KEYS = tuple(AskOptions.__dataclass_fields__)
"""The keys of ``feedback.model`` that :class:`AskOptions` reads; the model's factory gets the others."""


def split_model(spec: dict[str, Any]) -> tuple[AskOptions, dict[str, Any]]:
    """``feedback.model`` parsed into its :class:`AskOptions` and the model's own keys (as given);
    a ``ValueError`` names the key that does not parse.

    Example:
        >>> split_model({"budget": 200, "members": 3})
        (AskOptions(budget=200, ...), {'members': 3})
    """
    ask = parse_options(AskOptions, {k: v for k, v in spec.items() if k in ASK_KEYS}, "feedback.model")
    return ask, {k: v for k, v in spec.items() if k not in ASK_KEYS}


def model_with_defaults(spec: dict[str, Any]) -> dict[str, Any]:
    """``feedback.model`` as the run it describes: every key of :class:`AskOptions` and of a built-in
    model's options at its default where ``spec`` leaves it out (a plugin model's keys as given), so
    ``lafite compare`` matches an archived run to a config that writes a default out. ``{}``: no model.
    These are today's defaults (were one changed, runs archived without the key would need retraining).

    Example:
        >>> model_with_defaults({"budget": 200})["random_share"], model_with_defaults({})
        (0.0, {})
    """
    if not spec:
        return {}
    from lafite_core.feedback.model import BUILTIN

    try:
        options, own = split_model(spec)
        ask = asdict(options)
        if ask["name"] in BUILTIN:
            declared: Any = BUILTIN[ask["name"]]  # declare_options gives the factory its .options
            own = asdict(parse_options(declared.options, own, "feedback.model"))
    except ValueError:
        return dict(spec)  # one that does not parse is compared as written
    return {**ask, **own}
