"""The rule oracle: the teaching rules of :mod:`lafite_core.feedback.rules` on privileged state.

The rules themselves (what is judged in which phase, with which thresholds) live in the core, so
that the scene text and the LLM's evaluator prompt state the same ones; ``feedback.rules`` sets
their thresholds for every teacher at once. This plugin adds the simulated-teacher noise
(:mod:`lafite_rule_oracle.noise`) and ``events_once`` bookkeeping.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.advice import advise
from lafite_core.feedback.rules import EVENT, RULE_KEYS, Rules, decide, measure
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.options import BOUNDS, parse_split
from lafite_core.values import Query, Transition, Verdict
from lafite_rule_oracle.noise import Noise

Thresholds = Rules
"""The rules' thresholds, by their older name here (:class:`lafite_core.feedback.rules.Rules`)."""


def judge_transition(task: TaskSpec, tr: Transition, th: Rules | None = None) -> tuple[int, str]:
    """Judge ``tr`` on ``task`` (by ``th``, else the task's own rules): returns (score, reason).

    Example:
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> from lafite_core.values import SceneState, Transition
        >>> a = SceneState(objects={"gripper": (0, 0, 1.0), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> b = SceneState(objects={"gripper": (0, 0, 0.95), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
        >>> judge_transition(BUILTIN_TASKS["lift"], Transition(a, b))
        (1, 'approach: gripper 5.0 cm closer to cube')
    """
    score, reason, _ = assess(task, tr, th)
    return score, reason


def assess(task: TaskSpec, tr: Transition, th: Rules | None = None) -> tuple[int, str, float]:
    """:func:`judge_transition` plus the signed progress it judged (metres, or radians for a door)."""
    if th is not None:
        task = _with(task, th)
    return decide(task, measure(task, tr))


def _with(task: TaskSpec, rules: Rules) -> TaskSpec:
    """``task`` with ``rules``, checked as ``feedback.rules`` is (``from_above``, ``grasp_xy`` need a top)."""
    return task if task.rules == rules else task.with_rules(asdict(rules))


class RuleOracle(FeedbackSource):
    """The scripted teacher: the task's rules on every query, optionally with noise.

    Its thresholds are the task's rules (``feedback.rules``: ``move``, ``near``, ``angle``,
    ``close_xy``, ``events_once``, ``near_move``, ``from_above``, ``grasp_xy``;
    :class:`~lafite_core.feedback.rules.Rules`), the ones the scene text and the LLM's prompt
    state. Options (``feedback.options``): the
    simulated-teacher noise of :class:`~lafite_rule_oracle.noise.Noise` (``mistake``, ``skip``,
    ``skip_below``, ``equal``, ``myopic``, ``stochastic``, ``delay``, ``seed``). With ``advice``
    (a run's ``feedback.advice`` not ``off``) each verdict carries the direction toward the phase
    target from the queried state (:func:`lafite_core.feedback.advice.advise`); ``mistake`` flips
    each advised axis with its probability, and ``gives_advice: false`` turns the advice off.

    Args:
        task: the task, with its rules.
        thresholds: other rules than the task's (tests, benchmarks); ``None``: the task's.
        noise: the noise model (``None``: a perfect teacher).
        advice: give corrective advice with each verdict.
    """

    name = "rule_oracle"

    def __init__(
        self, task: TaskSpec, thresholds: Rules | None = None, noise: Noise | None = None, advice: bool = False
    ) -> None:
        self.task = _with(task, thresholds) if thresholds is not None else task
        self.advice = advice
        self.thresholds = self.task.rules
        self.noise = noise or Noise()
        self.paid: dict[int, tuple[int, set[str]]] = {}
        """Per env: (the vector step its episode started at, the good events paid in it)."""

    @staticmethod
    def from_options(task: TaskSpec, options: dict[str, Any] | None = None, ctx: Any = None) -> RuleOracle:
        """The oracle for ``feedback.options``: :class:`~lafite_rule_oracle.noise.Noise` fields, and
        rule thresholds that override the task's rules for this oracle alone (a config moves them to
        ``feedback.rules``, which every teacher reads)."""
        given = dict(options or {})
        _, noise = parse_split((Rules, Noise), given, "feedback.options", BOUNDS)
        rules = {key: given[key] for key in given if key in RULE_KEYS}
        advice = bool(getattr(ctx, "advice", False)) and noise.gives_advice
        return RuleOracle(task.with_rules(rules), noise=noise, advice=advice)

    def judge(self, queries: list[Query]) -> list[Verdict]:
        out = []
        for q in queries:
            tr = q.transition
            if self.noise.myopic and tr.previous is not None:
                tr = Transition(tr.previous, tr.after, tr.actions[-1:], tr.previous)
            score, reason, progress = decide(self.task, measure(self.task, tr))
            if self.thresholds.events_once and score == 1 and progress == EVENT and reason != "task solved":
                score, reason, progress = self._once(q, reason)
            score, reason, info = self.noise.apply(q, score, reason, progress)
            text = {1: "good move", -1: "bad move", 0: "neutral"}[score]
            advice = None
            if self.advice:
                advice, flipped = self.noise.advise(advise(self.task, q.transition.after))
                if flipped:
                    info = {**info, "advice_flipped": flipped}
            out.append(Verdict(score, text=f"{text} ({reason})", source=self.name, info=info, advice=advice))
        return out

    def _once(self, q: Query, reason: str) -> tuple[int, str, float]:
        """``events_once``: the first good event of its kind this episode pays, a repeat is 0."""
        start = q.step - q.transition.after.step  # constant within one episode of one env
        episode, paid = self.paid.get(q.env_index, (start, set()))
        if episode != start:
            paid = set()
        self.paid[q.env_index] = (start, paid)
        kind = reason.split(" (")[0]
        if kind in paid:
            return 0, f"{kind} again (paid once per episode)", 0.0
        paid.add(kind)
        return 1, reason, EVENT

    def state_dict(self) -> dict[str, Any]:
        return {**self.noise.state_dict(), "paid": {i: [e, sorted(p)] for i, (e, p) in self.paid.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.noise.load_state_dict(state)
        self.paid = {int(i): (int(e), set(p)) for i, (e, p) in state.get("paid", {}).items()}


# what `lafite plugins --json` lists: the noise (the thresholds are feedback.rules, for every teacher)
RuleOracle.from_options.options = Noise  # type: ignore[attr-defined]
