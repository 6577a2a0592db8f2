"""Reading ``lafite judge-bench``'s results (:mod:`lafite_core.experiments.judge_bench`): the
markdown table, the coverage-accuracy plot, and the evaluation success a teacher's accuracy implies
on an error-tolerance curve (``benchmarks/teachers.py``'s ``teachers.json``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def expected_success(accuracy: float, tolerance: list[tuple[float, float]]) -> float | None:
    """Evaluation success read off an error-tolerance curve ``[(mistake rate, success), ...]`` at
    the mistake rate ``1 - accuracy`` (linear between measured points, clamped at the ends)."""
    if not tolerance:
        return None
    pts = sorted(tolerance)
    eps = 1.0 - accuracy
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    return float(np.interp(eps, xs, ys))


def tolerance_curve(path: str | os.PathLike[str]) -> list[tuple[float, float]]:
    """``(mistake rate, mean eval success)`` from ``benchmarks/teachers.py``'s ``teachers.json``:
    the ``k4`` arm is 0, the ``eps<rate>`` arms their rate."""
    data = json.loads(Path(path).read_text())
    arms = data.get("arms", data)
    out = []
    for name, arm in arms.items():
        rate = 0.0 if name == "k4" else float(name[3:]) if name.startswith("eps") else None
        if rate is not None and arm.get("eval_success_mean") is not None:
            out.append((rate, float(arm["eval_success_mean"])))
    return sorted(out)


def percent(x: float | None) -> str:
    """A whole percent, except that a fraction strictly between 0 and 1 never shows as 0% or 100%
    (239 of 240 is 99.6%, not 100%)."""
    if x is None:
        return "-"
    if 0 < x < 1 and round(x * 100) in (0, 100):
        return f"{x:.1%}" if 0.001 <= x <= 0.999 else ("<0.1%" if x < 0.5 else ">99.9%")
    return f"{x:.0%}"


def _acc(point: dict[str, Any]) -> str:
    """Accuracy with its 95% interval and the number of answers it is over: ``90% [86-93%] (n=240)``."""
    acc, ci, n = point.get("accuracy"), point.get("accuracy_ci95"), point.get("answered")
    if acc is None or ci is None:
        return percent(acc)
    return f"{percent(acc)} [{ci[0]:.0%}-{ci[1]:.0%}] (n={n})"


def report(results: dict[str, Any]) -> str:
    """The markdown table: accuracy on answered decisive queries, coverage, errors, per phase, and
    for confidence-scored sources one row per ``min_margin`` in 0.0 / 0.3 / 0.6."""
    phases = results["phases"]
    lines = [
        f"{results['task']}: {results['transitions']} transitions (oracle labels {results['oracle_labels']}); "
        "accuracy = agreement with the oracle on the decisive queries the teacher answered, balanced = the mean "
        "of its accuracies on good and on bad moves (50% for a teacher that always gives one answer), "
        "coverage = the fraction of those it answered; errors and abstentions never count as agreement; "
        "[brackets]: 95% Wilson interval, n: the answers it is over",
        "",
        "| source | accuracy | balanced | coverage | errors | signs the oracle's neutrals | "
        + " | ".join(f"{p} acc / cov" for p in phases)
        + " | latency p50 | tokens / query |"
        + (" expected eval success |" if "tolerance_curve" in results else ""),
        "|---|---|---|---|---|---|"
        + "---|" * len(phases)
        + "---|---|"
        + ("---|" if "tolerance_curve" in results else ""),
    ]
    for label, r in results["sources"].items():
        rows = [(label, r, r["balanced_accuracy"], r["coverage"], r["per_phase"])]
        if r["curve"][0]["min_margin"] is not None:
            rows = [
                (
                    f"{label} (min_margin {p['min_margin']})",
                    p,
                    p["balanced_accuracy"],
                    p["coverage"],
                    p["per_phase"],
                )
                for p in r["curve"]
                if p["min_margin"] in (0.0, 0.3, 0.6)
            ]
        for name, point, bal, cov, per in rows:
            acc = point.get("accuracy")
            cells = " | ".join(f"{_acc(per[p])} / {percent(per[p]['coverage'])}" for p in phases)
            lat = f"{r['latency_p50_s']:.3f} s" if r["latency_p50_s"] is not None else "-"
            extra = ""
            if "tolerance_curve" in results:
                exp = expected_success(acc, results["tolerance_curve"]) if acc is not None else None
                extra = f" {percent(exp)} |"
            lines.append(
                f"| {name} | {_acc(point)} | {percent(bal)} | {percent(cov)} | {r['errors']} "
                f"| {percent(r['signed_on_neutral'])} | {cells} "
                f"| {lat} | {r['tokens_per_query']:.0f} |{extra}"
            )
    advised = {label: r["advice"] for label, r in results["sources"].items() if "advice" in r}
    if advised:
        axes = list(next(iter(advised.values()))["per_axis"])
        lines += ["", "Advice (`--advice`): the share of queries a teacher advised on, and per axis the share of its "
                  "advised signs that are the oracle's where both advised that axis [n]", "",
                  "| source | advised | " + " | ".join(axes) + " |", "|---|---|" + "---|" * len(axes)]  # fmt: skip
        for label, a in advised.items():
            cells = " | ".join(f"{percent(a['per_axis'][x]['agreement'])} [{a['per_axis'][x]['n']}]" for x in axes)
            lines.append(f"| {label} | {percent(a['given'])} | {cells} |")
    return "\n".join(lines) + "\n"


def plot_coverage_accuracy(results: dict[str, Any], png: Path) -> None:
    """Coverage-accuracy: one panel overall and one per phase; a line per confidence-scored source
    (its ``min_margin`` sweep), a point per other source. Dashed: the accuracy of always giving the
    commoner answer (overall labels); dotted: 50%."""
    from matplotlib.figure import Figure  # no pyplot: a notebook's backend and figures are left alone

    from lafite_core.training.plots import save_figure

    panels = ["all", *results["phases"]]
    fig = Figure(figsize=(3.3 * len(panels), 3.2))
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for i, (label, r) in enumerate(results["sources"].items()):
            pts = [p if panel == "all" else p["per_phase"][panel] for p in r["curve"]]
            xy = [(p["coverage"], p["accuracy"]) for p in pts if p["coverage"] and p["accuracy"] is not None]
            if not xy:
                continue
            xs, ys = zip(*xy)
            ax.plot(xs, ys, "-o" if len(xy) == 1 else "-", ms=5, color=f"C{i}", label=label)
        labels = results["oracle_labels"]
        decisive = labels["good"] + labels["bad"]
        if decisive:  # what answering one word to everything scores on these labels
            ax.axhline(max(labels["good"], labels["bad"]) / decisive, color="grey", lw=0.8, ls="--")
        ax.axhline(0.5, color="grey", lw=0.8, ls=":")
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("coverage (answered / decisive)")
        ax.set_title(panel)
    axes[0][0].set_ylabel("accuracy on answered")
    axes[0][-1].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"judge-bench: {results['task']}, {results['transitions']} transitions", fontsize=9)
    fig.tight_layout()
    save_figure(fig, png)
