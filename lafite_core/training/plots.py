"""Learning-curve figures (matplotlib, headless)."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

from lafite_core.atomic import replace_atomic

WINDOW = 100
"""Episodes behind each point of a success-rate curve (a rolling mean; per-iteration rates are noise)."""


def save_figure(fig: Any, png: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Save ``fig`` as ``png`` through a temp file of its own and a rename
    (:func:`~lafite_core.atomic.replace_atomic`): never a half-written figure."""
    fmt = Path(png).suffix[1:].lower() or "png"  # the temp file's suffix would not say it for a bare name
    return replace_atomic(png, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt))


def rolling_success(rows: list[dict[str, str]], window: int = WINDOW) -> tuple[list[int], list[float], list[int]]:
    """Training success rate as a rolling mean over the last ``window`` finished episodes.

    Returns env steps, rates and the number of episodes behind each point (fewer than
    ``window`` early on); iterations before any episode finished have no point.

    Example:
        >>> rows = [{"env_steps": "512", "episodes": "0", "success_rate": ""},
        ...         {"env_steps": "1024", "episodes": "4", "success_rate": "0.5"},
        ...         {"env_steps": "1536", "episodes": "4", "success_rate": "1.0"}]
        >>> rolling_success(rows, window=6)
        ([1024, 1536], [0.5, 0.8333333333333334], [4, 6])
    """
    recent: list[tuple[int, float]] = []  # (episodes, successes) per iteration, newest last
    steps, rates, counts = [], [], []
    for row in rows:
        n = int(row.get("episodes") or 0)
        if n == 0 or row.get("success_rate", "") == "":
            continue
        recent.append((n, n * float(row["success_rate"])))
        total, wins, kept = 0, 0.0, 0
        for n_i, w_i in reversed(recent):
            take = min(n_i, window - total)
            total, wins, kept = total + take, wins + w_i * take / n_i, kept + 1
            if total >= window:
                break
        recent = recent[-kept:]
        steps.append(int(row["env_steps"]))
        rates.append(wins / total)
        counts.append(total)
    return steps, rates, counts


def _read_metrics(path: str | os.PathLike[str]) -> tuple[dict[str, list[float]], list[dict[str, str]]]:
    cols: dict[str, list[float]] = {"env_steps": [], "mean_env_return": [], "mean_episode_length": []}
    with open(path, encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        if row.get("success_rate", "") == "":
            continue
        for key in cols:
            cols[key].append(float(row[key]))
    return cols, rows


def no_episode_note(ax, what: str = "no episode has finished yet") -> None:
    """Say so on an axis that has nothing to show, instead of leaving it empty."""
    ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, color="0.4")


def plot_run(metrics_csv: str | os.PathLike[str], out_png: str | os.PathLike[str], title: str = "") -> Path:
    """Plot success rate (rolling mean over the last :data:`WINDOW` episodes), env return and episode length."""
    from matplotlib.figure import Figure  # no pyplot: a notebook's backend and figures are left alone

    cols, rows = _read_metrics(metrics_csv)
    steps, rates, counts = rolling_success(rows)
    fig = Figure(figsize=(13, 3.6))
    axes = fig.subplots(1, 3)
    series = [
        (steps, rates),
        (cols["env_steps"], cols["mean_env_return"]),
        (cols["env_steps"], cols["mean_episode_length"]),
    ]
    labels = (
        f"training success (last {WINDOW} episodes)",
        "env return per episode",
        "episode length",
    )
    for ax, (x, y), label in zip(axes, series, labels):
        if x:
            ax.plot(x, y, color="tab:blue")
        else:
            no_episode_note(ax)
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    from matplotlib.ticker import PercentFormatter

    axes[0].yaxis.set_major_formatter(PercentFormatter(1.0))  # percentages, as every other output prints them
    if counts and counts[-1] < WINDOW:
        axes[0].annotate(f"{counts[-1]} episodes so far", (0.02, 0.92), xycoords="axes fraction", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out_png)
