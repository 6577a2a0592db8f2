"""``lafite judge-bench``: how well does a teacher judge, independently of RL?

A fixed, seeded set of transitions is collected on a task from scripted good behaviour,
perturbed behaviour and random behaviour (windows of ``k`` steps, so every phase appears),
labelled by the rule oracle, and saved (``transitions.jsonl``) so that any source can be scored
later on exactly the same questions. Each source is scored against the oracle's decisive labels:
accuracy on the queries it answered (errors and abstentions never count as agreement), coverage
(the fraction it answered), errors, per phase; a coverage-accuracy curve over ``min_margin`` for
confidence-scored sources (``verdict: logprobs``); the confusion matrix, latency, tokens and cost.
Writes ``judge_bench.json``, ``judge_bench.md`` and ``judge_bench.png`` (the table and the plot:
:mod:`lafite_core.experiments.judge_bench_report`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lafite_core.atomic import write_atomic
from lafite_core.config import ConfigError
from lafite_core.experiments.judge_bench_report import (
    expected_success,
    plot_coverage_accuracy,
    report,
    tolerance_curve,
)
from lafite_core.experiments.judge_bench_set import (
    BEHAVIOURS,
    DECISIVE,
    EPISODES,
    NEUTRAL,
    SOLVER_OPTIONS,
    ScriptedSolver,
    balance,
    collect,
    label,
    row_query,
    solver_options,
)
from lafite_core.feedback.loop import read_jsonl
from lafite_core.options import parse_options
from lafite_core.values import SceneState

__all__ = [
    "BEHAVIOURS",
    "LABELS",
    "MARGINS",
    "SOLVER_OPTIONS",
    "ScriptedSolver",
    "balance",
    "collect",
    "label",
    "coverage_accuracy",
    "expected_success",
    "parse_source_spec",
    "report",
    "run_judge_bench",
    "score_source",
    "solver_options",
    "wilson",
    "tolerance_curve",
]

LABELS = ("good", "bad", "neutral")


def _label(score: int) -> str:
    return {1: "good", -1: "bad", 0: "neutral"}[score]


def score_source(source: Any, rows: list[dict[str, Any]], batch: int = 16, task: Any = None) -> dict[str, Any]:
    """A teacher's scores on ``rows``; with ``task``, also its advice against the oracle's (when it advises)."""
    verdicts = []
    for i in range(0, len(rows), batch):
        verdicts.extend(source.judge([row_query(j, r) for j, r in enumerate(rows[i : i + batch])]))
    confusion = {o: {v: 0 for v in LABELS} for o in LABELS}
    for r, v in zip(rows, verdicts):
        confusion[_label(r["oracle"])][_label(v.score if v is not None else 0)] += 1
    lat = [v.latency_s for v in verdicts if v is not None]
    n = len(rows)
    tokens = sum((v.info.get("prompt_tokens", 0) + v.info.get("completion_tokens", 0)) for v in verdicts if v)
    decisive = [(r, v) for r, v in zip(rows, verdicts) if r["oracle"] != 0]
    phases = sorted({r["phase"] for r in rows})
    own = _point([(r, v.score if _answered(v) else 0) for r, v in decisive], phases)
    return {
        "queries": n,
        # agreement on what the teacher answered: an error or an abstention never counts as agreeing
        "accuracy": own["accuracy"],
        "accuracy_ci95": own["accuracy_ci95"],
        "answered": own["answered"],
        "balanced_accuracy": own["balanced_accuracy"],
        "coverage": own["coverage"],
        "errors": sum(1 for v in verdicts if v is not None and v.error),
        "abstain_rate": sum(1 for v in verdicts if not _answered(v)) / n if n else None,
        "signed_on_neutral": _rate([_answered(v) for r, v in zip(rows, verdicts) if r["oracle"] == 0]),
        "confusion": confusion,
        "per_phase": own["per_phase"],
        "curve": coverage_accuracy(decisive, phases),
        "latency_p50_s": float(np.percentile(lat, 50)) if lat else None,
        "latency_p95_s": float(np.percentile(lat, 95)) if lat else None,
        "tokens_per_query": tokens / n if n else 0.0,
        "cost_per_query_usd": sum(v.info.get("cost_usd", 0.0) for v in verdicts if v) / n if n else 0.0,
        **({"advice": advice_scores(task, rows, verdicts)} if task is not None else {}),
    }


def advice_scores(task: Any, rows: list[dict[str, Any]], verdicts: list[Any]) -> dict[str, Any]:
    """How a teacher's advice (``feedback.advice``) compares with the oracle's from the same state:
    ``given`` (the share of queries with advice), and per axis the share of its advised signs that
    are the oracle's (``agreement``) over the queries where both advised that axis (``n``)."""
    from lafite_core.feedback.advice import AXES, advise

    given = [(r, v.advice) for r, v in zip(rows, verdicts) if v is not None and v.advice is not None]
    per_axis: dict[str, Any] = {}
    for i, axis in enumerate(AXES):
        pairs = []
        for r, adv in given:
            want = advise(task, SceneState.from_dict(r["after"]))
            if want is not None and want[i] != 0 and adv[i] != 0:
                pairs.append(adv[i] == want[i])
        per_axis[axis] = {"agreement": _rate(pairs), "n": len(pairs)}
    return {"given": len(given) / len(rows) if rows else None, "per_axis": per_axis}


def _answered(v: Any) -> bool:
    return v is not None and v.error is None and v.score != 0


def _rate(xs: list[bool]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _point(signed: list[tuple[dict[str, Any], int]], phases: list[str]) -> dict[str, Any]:
    """Coverage (nonzero signs / all) and accuracy (signs equal to the oracle's / nonzero), overall and per phase."""

    def stats(sel: list[tuple[dict[str, Any], int]]) -> dict[str, Any]:
        answered = [(r, s) for r, s in sel if s != 0]
        good, bad = (_rate([s == r["oracle"] for r, s in answered if r["oracle"] == lab]) for lab in (1, -1))
        agree = sum(s == r["oracle"] for r, s in answered)
        return {
            "coverage": len(answered) / len(sel) if sel else None,
            "accuracy": _rate([s == r["oracle"] for r, s in answered]),
            "answered": len(answered),
            "accuracy_ci95": wilson(agree, len(answered)),
            # mean of the accuracies on good and on bad moves: 50% for a teacher that always says one thing
            "balanced_accuracy": None if good is None or bad is None else (good + bad) / 2,
        }

    return {**stats(signed), "per_phase": {p: stats([(r, s) for r, s in signed if r["phase"] == p]) for p in phases}}


def wilson(k: int, n: int, z: float = 1.96) -> list[float] | None:
    """The Wilson score interval of ``k`` successes in ``n`` (95% by default); ``None`` for ``n`` = 0.

    Example:
        >>> [round(x, 3) for x in wilson(216, 240)]
        [0.856, 0.932]
    """
    if n == 0:
        return None
    p, z2 = k / n, z * z
    centre, half = (p + z2 / (2 * n)) / (1 + z2 / n), z * (p * (1 - p) / n + z2 / (4 * n * n)) ** 0.5 / (1 + z2 / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


MARGINS = tuple(round(m, 2) for m in np.arange(0.0, 1.0, 0.05))


def coverage_accuracy(decisive: list[tuple[dict[str, Any], Any]], phases: list[str]) -> list[dict[str, Any]]:
    """Coverage and accuracy on the oracle's decisive labels as the abstention threshold rises.

    For verdicts with a confidence (``info["margin"]``, from ``verdict: logprobs``), each
    ``min_margin`` in :data:`MARGINS` keeps the answers whose ``|margin|`` exceeds it and takes
    their sign; other sources give one point, at the coverage they chose themselves.
    """
    scored = [v is not None and v.error is None and "margin" in v.info for _, v in decisive]
    if not decisive or sum(scored) < len(decisive) / 2:
        return [{"min_margin": None, **_point([(r, v.score if _answered(v) else 0) for r, v in decisive], phases)}]
    curve = []
    for m in MARGINS:
        signed = []
        for (r, v), ok in zip(decisive, scored):
            margin = v.info["margin"] if ok else 0.0
            signed.append((r, (1 if margin > 0 else -1) if abs(margin) > m else 0))
        curve.append({"min_margin": m, **_point(signed, phases)})
    return curve


def parse_source_spec(spec: str) -> tuple[str, str, dict[str, Any]]:
    """``[LABEL=]NAME[ YAML-options]``, e.g. ``noisy=rule_oracle {mistake: 0.2}``."""
    label, _, rest = spec.partition("=") if "=" in spec.split(" ", 1)[0] else ("", "", spec)
    name, _, raw = rest.strip().partition(" ")
    try:
        options = yaml.safe_load(raw) if raw.strip() else {}
    except yaml.YAMLError:
        raise ConfigError(f"--source {spec!r}: the options after the name are not valid YAML") from None
    if not isinstance(options, dict):
        raise ConfigError(f"--source {spec!r}: options must be a mapping such as {{mistake: 0.2}}")
    return label or name, name, options


def run_judge_bench(
    task_name: str,
    specs: list[str],
    out: str | os.PathLike[str],
    episodes: int = EPISODES,
    seed: int = 0,
    transitions: str | None = None,
    limit: int | None = None,
    tolerance: str | None = None,
    decisive: int = DECISIVE,
    neutral: int = NEUTRAL,
    model: str | None = None,
    model_answers: tuple[int, ...] = (),
    advice: bool = False,
) -> dict[str, Any]:
    """Score every ``--source`` spec on the saved (or freshly collected) transitions; with
    ``tolerance`` (a ``teachers.json``), also the evaluation success each teacher's accuracy
    implies on that error-tolerance curve. A freshly collected set is balanced (:func:`balance`:
    ``decisive`` and ``neutral`` transitions); a saved one is used whole. With ``model`` (a
    feedback model spec, ``NAME[ YAML options]``), also that model's learning curve on each
    teacher's answers (:mod:`lafite_core.experiments.judge_bench_model`). With ``advice``, the
    teachers are asked for corrective advice too (``feedback.advice``), scored per axis against
    the oracle's (:func:`advice_scores`)."""
    from lafite_core.config import config_from_dict
    from lafite_core.training.train import resolve

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup = resolve(config_from_dict({"task": task_name, "feedback": {"source": "none"}}))
    if "rule_oracle" not in setup.registry.sources:
        raise ConfigError("judge-bench labels its transitions with the rule_oracle source, which is not registered")
    _check_inputs(setup, specs, transitions, tolerance)
    rows = _bench_rows(setup, task_name, out, episodes, seed, transitions, limit, decisive, neutral)
    results: dict[str, Any] = {
        "task": task_name,
        "transitions": len(rows),
        "oracle_labels": {lab: sum(_label(r["oracle"]) == lab for r in rows) for lab in LABELS},
        "phases": sorted({r["phase"] for r in rows}),
        "sources": {},
    }
    make_model = _model_factory(setup, model, seed) if model else None
    for spec in specs:
        name_shown, scored = _score_spec(setup, task_name, spec, rows, out, make_model, model_answers, seed, advice)
        results["sources"][name_shown] = scored
    _write_results(results, out, tolerance, model)
    return results


def _check_inputs(setup: Any, specs: list[str], transitions: str | None, tolerance: str | None) -> None:
    """Every ``--source`` spec (name, options, label) and file, before any episode is collected or
    teacher asked: a mistake found after an LLM's answers would lose them."""
    from lafite_core.config import config_from_dict

    labels: set[str] = set()
    for spec in specs:
        shown, name, options = parse_source_spec(spec)
        factory = setup.registry.sources.get(name)
        if factory is None:
            raise ConfigError(
                f"--source {spec!r}: unknown source {name!r}; valid sources are {sorted(setup.registry.sources)}"
            )
        declared = getattr(factory, "options", None)
        if isinstance(declared, type) and dataclasses.is_dataclass(declared):
            try:  # as _score_spec reads them (the oracle's rule thresholds become feedback.rules)
                fb = config_from_dict(
                    {"task": setup.cfg.task, "feedback": {"source": name, "options": options}}
                ).feedback
                parse_options(declared, fb.source_options(), f"--source {spec!r}")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if shown in labels:
            raise ConfigError(f"--source {spec!r}: the label {shown!r} is taken; give each source its own LABEL=")
        labels.add(shown)
    for flag, path in (("--transitions", transitions), ("--tolerance", tolerance)):
        if path and not Path(path).is_file():
            raise ConfigError(f"{flag} {path}: no such file")
    if tolerance:
        try:
            tolerance_curve(tolerance)
        except (ValueError, AttributeError, TypeError) as exc:
            raise ConfigError(
                f"--tolerance {tolerance}: not a teachers.json of benchmarks/teachers.py ({exc})"
            ) from None


def _bench_rows(
    setup: Any,
    task_name: str,
    out: Path,
    episodes: int,
    seed: int,
    transitions: str | None,
    limit: int | None,
    decisive: int,
    neutral: int,
) -> list[dict[str, Any]]:
    """The transitions scored: the saved ones (``transitions``) or freshly collected, balanced and
    saved to ``out/transitions.jsonl``; labelled by the registered ``rule_oracle`` source on the
    scene text of the ``describe_scene`` hook."""
    if transitions:
        rows = read_jsonl(transitions)
        if rows and rows[0]["task"] != task_name:
            raise ConfigError(f"--transitions {transitions}: recorded on task {rows[0]['task']!r}, not {task_name!r}")
    else:
        rows = collect(setup.task, episodes, seed)
    if limit:
        rows = rows[:limit]
    oracle = setup.registry.sources["rule_oracle"](setup.task, {}, None)
    rows = label(setup.task, rows, oracle, lambda task, tr: setup.pm.hook.describe_scene(task=task, transition=tr))
    if not transitions:
        rows = balance(rows, decisive, neutral, seed)
        write_atomic(out / "transitions.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    return rows


def _score_spec(
    setup: Any,
    task_name: str,
    spec: str,
    rows: list[dict[str, Any]],
    out: Path,
    make_model: Any,
    model_answers: tuple[int, ...],
    seed: int,
    advice: bool = False,
) -> tuple[str, dict[str, Any]]:
    """One ``--source`` spec's label and its scores on ``rows`` (with ``make_model``, also the
    learning curve of that model on its answers); the source is closed after."""
    from lafite_core.config import config_from_dict
    from lafite_core.training.train import make_source, resolve

    name_shown, name, options = parse_source_spec(spec)
    fb = {"source": name, "options": options, "advice": "reward" if advice else "off"}
    cfg = config_from_dict({"task": task_name, "feedback": fb})
    source = make_source(resolve(cfg, setup.pm), str(out))
    try:
        scored = {"source": name, **score_source(source, rows, task=setup.task if advice else None)}
        if make_model is not None:
            from lafite_core.experiments.judge_bench_model import ANSWERS, model_curve

            scored["model_curve"] = model_curve(setup.task, source, rows, make_model, model_answers or ANSWERS, seed)
    finally:
        if source is not None:
            source.close()
    return name_shown, scored


def _write_results(results: dict[str, Any], out: Path, tolerance: str | None, model: str | None) -> None:
    """With ``tolerance``, each source's expected success; then ``judge_bench.json``, ``.md``
    (printed too) and ``.png`` in ``out``."""
    curve = tolerance_curve(tolerance) if tolerance else []
    if curve:
        results["tolerance_curve"] = curve
        for r in results["sources"].values():
            r["expected_success"] = expected_success(r["accuracy"], curve) if r["accuracy"] is not None else None
    table = report(results)
    if model:
        from lafite_core.experiments.judge_bench_model import curve_report

        results["model"] = model
        table += curve_report(results)
    write_atomic(out / "judge_bench.json", json.dumps(results, indent=2))
    write_atomic(out / "judge_bench.md", table)
    plot_coverage_accuracy(results, out / "judge_bench.png")
    print(table)


def _model_factory(setup: Any, spec: str, seed: int) -> Any:
    """``--model NAME[ YAML options]``: a function that builds a fresh, untrained model."""
    name, _, text = spec.strip().partition(" ")
    options = yaml.safe_load(text) if text.strip() else {}
    if name not in setup.registry.models:
        raise ConfigError(f"--model: unknown feedback model {name!r}; valid models are {sorted(setup.registry.models)}")
    if not isinstance(options, dict):
        raise ConfigError(f"--model {spec!r}: expected NAME or 'NAME {{option: value}}', received options {options!r}")
    factory = setup.registry.models[name]
    try:
        factory(setup.task, options, seed)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"--model: {str(exc).splitlines()[0]}") from None
    return lambda: factory(setup.task, options, seed)
