"""Learning-curve figures (matplotlib, headless)."""

from __future__ import annotations

import csv
import os
from pathlib import Path


def _read_metrics(path: str | os.PathLike[str]) -> dict[str, list[float]]:
    cols: dict[str, list[float]] = {
        "env_steps": [],
        "success_rate": [],
        "mean_env_return": [],
        "mean_episode_length": [],
    }
    with open(path, encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if row.get("success_rate", "") == "":
                continue
            for key in cols:
                cols[key].append(float(row[key]))
    return cols


def plot_run(metrics_csv: str | os.PathLike[str], out_png: str | os.PathLike[str], title: str = "") -> Path:
    """Plot success rate, env return and episode length against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = _read_metrics(metrics_csv)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key, label in zip(
        axes,
        ("success_rate", "mean_env_return", "mean_episode_length"),
        ("training success rate", "env return per episode", "episode length"),
    ):
        ax.plot(cols["env_steps"], cols[key], color="tab:blue")
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out)
    return out
