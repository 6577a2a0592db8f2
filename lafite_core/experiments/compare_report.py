"""What a sweep reports: ``summary.json`` / ``summary.md`` (the table), ``compare.png`` (the
curves, a band over seeds) and the per-arm clips, from the runs' own ``eval.json`` and
``metrics.csv`` (:func:`lafite_core.experiments.compare.run_compare` calls :func:`summarize`)."""

from __future__ import annotations

import csv
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lafite_core.atomic import write_atomic

CLIP_SIZE = 160
"""Pixels (square) of the per-arm clips: a 100-step GIF stays around a megabyte."""


def record_clips(out: Path, arms: list[str], seeds: list[int]) -> dict[str, str]:
    """One evaluation episode per arm as ``clips/<arm>.gif``; per arm the path (relative to
    ``out``) or why there is none (a run restored from an archive has no checkpoint)."""
    from lafite_core.training.saved_runs import latest_checkpoint, video_run

    made: dict[str, str] = {}
    for arm in arms:
        run = next((out / arm / f"seed{s}" for s in seeds if latest_checkpoint(out / arm / f"seed{s}")), None)
        if run is None:
            made[arm] = "no checkpoint here (runs restored from an archive keep none)"
            continue
        gif = out / "clips" / f"{arm}.gif"
        gif.parent.mkdir(exist_ok=True)
        res = video_run(run, gif, episodes=1, size=CLIP_SIZE)
        ok = "solved" if res["episodes"][0]["success"] else "not solved"
        made[arm] = f"clips/{arm}.gif"
        print(f"lafite compare: {arm}: clip of {run.name} ({ok}, {res['frames']} frames) in {gif}", file=sys.stderr)
    return made


def _metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def steps_to_success(rows: list[dict[str, str]], level: float = 0.5, window: int = 100) -> int | None:
    """Env steps at which the training success rate over the last ``window`` episodes first reaches ``level``.

    Only points with a full window count: a lucky handful of early episodes is not "50% success".

    Example:
        >>> rows = [{"env_steps": str(512 * i), "episodes": "50", "success_rate": str(r)}
        ...         for i, r in enumerate([0.0, 0.6, 0.2, 0.9], start=1)]
        >>> steps_to_success(rows)
        2048
    """
    from lafite_core.training.plots import rolling_success

    for step, rate, count in zip(*rolling_success(rows, window)):
        if count >= window and rate >= level:
            return step
    return None


def _run_summary(d: Path, seed: int) -> dict[str, Any]:
    """One run's row of the summary, from its ``eval.json``, ``metrics.csv`` and (when there)
    ``wall.json``, ``ray.json`` and ``code.json``."""
    ev = json.loads((d / "eval.json").read_text())
    code = json.loads((d / "code.json").read_text()) if (d / "code.json").exists() else {}
    rows = _metrics(d)
    wall = json.loads((d / "wall.json").read_text())["wall_s"] if (d / "wall.json").exists() else None
    placed = json.loads((d / "ray.json").read_text()) if (d / "ray.json").exists() else {}
    config = yaml.safe_load((d / "config.yaml").read_text()) if (d / "config.yaml").exists() else {}
    return {
        "seed": seed,
        "eval_success": ev["success_rate"],
        "eval_length": ev["mean_episode_length"],
        "steps_to_50pct": steps_to_success(rows),
        "queries": sum(int(r["queries"]) for r in rows),
        "teacher_errors": sum(int(r["teacher_errors"]) for r in rows),
        "first_teacher_error": ev.get("first_teacher_error"),
        "tokens": sum(int(r.get("prompt_tokens") or 0) + int(r.get("completion_tokens") or 0) for r in rows),
        "env_steps": int(rows[-1]["env_steps"]) if rows else 0,
        "num_envs": (config.get("env") or {}).get("num_envs"),
        "eval_episodes": ev.get("episodes"),
        "wall_s": wall,
        "attempts": placed.get("attempts", 1),
        "node": placed.get("node"),
        "code": "+".join(dict.fromkeys(str(a) for a in code.get("attempts", [code.get("source")]))) if code else None,
        "libraries": code.get("versions"),
        # its attempts' known machines ("A+B": resumed on another); ones from before machines were kept say nothing
        "machine": "+".join(dict.fromkeys(m for m in code.get("machines") or [] if m)) or None,
    }


def _arm_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """An arm's entry: its runs and their means and totals."""
    succ = [r["eval_success"] for r in runs]
    walls = [r["wall_s"] for r in runs if r["wall_s"]]
    return {
        "runs": runs,
        "eval_success_mean": float(np.mean(succ)),
        "eval_success_std": float(np.std(succ)),
        "eval_length_mean": float(np.mean([r["eval_length"] for r in runs])),
        "queries_mean": float(np.mean([r["queries"] for r in runs])),
        "teacher_errors": int(sum(r["teacher_errors"] for r in runs)),
        "tokens": int(sum(r["tokens"] for r in runs)),
        "wall_s": float(sum(r["wall_s"] or 0 for r in runs)),
        "wall_s_mean": float(np.mean(walls)) if walls else None,
    }


def _values(runs: list[dict[str, Any]], key: str) -> str:
    """One value, or the distinct ones (``"?"`` for runs that do not record it)."""
    seen = sorted({str(r.get(key) if r.get(key) is not None else "?") for r in runs})
    return seen[0] if len(seen) == 1 else "/".join(seen)


def _minutes(seconds: float | None) -> str:
    return "-" if not seconds else f"{seconds / 60:.1f} min"


def _summary_table(summary: dict[str, Any], seeds: list[int], clips: dict[str, str] | None) -> str:
    """``summary.md``: one row per arm, then the retried runs, the first teacher errors and the clips."""
    runs = [r for s in summary["arms"].values() for r in s["runs"]]
    steps, envs, episodes = (_values(runs, k) for k in ("env_steps", "num_envs", "eval_episodes"))
    lines = [
        f"seeds {seeds}; {steps} env steps per run on {envs} envs; evaluation: {episodes} deterministic "
        "episodes per run, teacher off; queries, errors and tokens are per arm over its seeds, wall time per run",
        "",
        "| arm | eval success (mean ± std) | episode length | steps to 50% training success | queries / run "
        "| teacher errors | tokens | wall time / run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for arm, s in summary["arms"].items():
        reach = ", ".join(str(r["steps_to_50pct"] or "never") for r in s["runs"])
        lines.append(
            f"| {arm} | {s['eval_success_mean']:.1%} ± {s['eval_success_std']:.1%} | {s['eval_length_mean']:.1f} "
            f"| {reach} | {s['queries_mean']:.0f} | {s['teacher_errors']} | {s['tokens']} "
            f"| {_minutes(s.get('wall_s_mean'))} |"
        )
    if summary["retried"]:
        lines += ["", f"Retried after a lost node: {', '.join(summary['retried'])}."]
    note = code_note(summary)
    if note:
        lines += ["", note]
    failed = [(arm, r) for arm, s in summary["arms"].items() for r in s["runs"] if r["first_teacher_error"]]
    if failed:
        lines.append("")
        lines += [f"- {arm} seed {r['seed']}: first teacher error: {r['first_teacher_error']}" for arm, r in failed]
    if clips:
        lines += ["", "One evaluation episode per arm (first seed; deterministic policy, teacher off):", ""]
        lines += ["| " + " | ".join(clips) + " |", "|" + "---|" * len(clips)]
        lines.append("| " + " | ".join(f"![{a}]({c})" if c.endswith(".gif") else c for a, c in clips.items()) + " |")
    return "\n".join(lines) + "\n"


def code_note(summary: dict[str, Any]) -> str:
    """One line on the code behind a summary's runs (``code.json``): the one source hash, or which
    runs each of several trained, with the library versions that differ ("unrecorded": runs from
    before ``code.json``; "a+b": a run resumed after a code change); and, where the runs come
    from more than one CPU type, which runs each trained on (:func:`machine_note`). Empty
    without runs.

    >>> run = lambda seed, code, torch="2.13": {"seed": seed, "code": code, "libraries": {"torch": torch}}
    >>> code_note({"arms": {"a": {"runs": [run(0, "abc"), run(1, "abc")]}}})
    'Code: abc (every run).'
    >>> code_note({"arms": {"a": {"runs": [run(0, "abc")]}, "b": {"runs": [run(0, None), run(1, "abc", "2.9")]}}})
    'Runs of 3 code versions (...): abc (torch 2.13): a s0; unrecorded: b s0; abc (torch 2.9): b s1.'
    """
    runs = [(arm, r) for arm, s in summary["arms"].items() for r in s["runs"]]
    libs = [r.get("libraries") or {} for _, r in runs]
    differ = sorted({k for a in libs for k in a if any(b.get(k) != a.get(k) for b in libs if b)})
    by: dict[str, list[str]] = {}
    for (arm, r), lib in zip(runs, libs):
        label = r.get("code") or "unrecorded"
        if r.get("code") and differ:
            label += " (" + ", ".join(f"{k} {lib.get(k)}" for k in differ) + ")"
        by.setdefault(label, []).append(f"{arm} s{r['seed']}")
    if not by:
        return ""
    machines = machine_note(runs)
    if len(by) == 1:
        return f"Code: {next(iter(by))} (every run)." + machines
    parts = "; ".join(f"{code}: {', '.join(names)}" for code, names in by.items())
    return f"Runs of {len(by)} code versions (a run is matched by its config, not its code): {parts}." + machines


def machine_note(runs: list[tuple[str, dict[str, Any]]]) -> str:
    """Where the (arm, run) pairs were trained on more than one CPU type (``code.json``'s
    ``machines``), a sentence saying which runs each trained on, else "": the same code and seed
    give another run on another CPU type. Runs from before ``machines`` was recorded are listed as
    "unrecorded" beside two known types; alone beside one, they say nothing.

    >>> run = lambda seed, cpu: ("a", {"seed": seed, "machine": cpu})
    >>> machine_note([run(0, "Xeon"), run(1, "Xeon"), run(2, None)])
    ''
    >>> machine_note([run(0, "Xeon"), run(1, "EPYC"), run(2, None)])
    ' Runs of 2 machine types (...): Xeon: a s0; EPYC: a s1; unrecorded: a s2.'
    >>> machine_note([run(0, "Xeon+EPYC"), run(1, "Xeon+EPYC")])  # each resumed on the other type
    ' Runs of 2 machine types (...): Xeon+EPYC: a s0, a s1.'
    """
    by: dict[str, list[str]] = {}
    for arm, r in runs:
        by.setdefault(r.get("machine") or "unrecorded", []).append(f"{arm} s{r['seed']}")
    known = len({m for label in by if label != "unrecorded" for m in label.split("+")})  # "A+B": a run on both
    if known < 2:
        return ""
    parts = "; ".join(f"{cpu}: {', '.join(names)}" for cpu, names in by.items())
    return f" Runs of {known} machine types (the same seed gives another run on another CPU type): {parts}."


def _where(out: Path, arm: str, seed: int, runs: dict[tuple[str, int], Path | None] | None = None) -> Path | None:
    """Where the run (``arm``, ``seed``) of a sweep in ``out`` is: ``runs``' entry (``None``: no
    run), else ``out/<arm>/seed<seed>``."""
    return (runs or {}).get((arm, seed), out / arm / f"seed{seed}")


def _finished(d: Path | None, finished_only: bool) -> bool:
    return d is not None and (not finished_only or (d / "eval.json").is_file())


def summarize(
    out: Path,
    arms: list[str],
    seeds: list[int],
    clips: dict[str, str] | None = None,
    finished_only: bool = False,
    runs: dict[tuple[str, int], Path | None] | None = None,
) -> dict[str, Any]:
    """Aggregate the runs' own ``eval.json`` and ``metrics.csv`` into summary.json/.md and compare.png
    (and the per-arm ``clips`` of :func:`record_clips`, when given). ``finished_only``: leave out
    the runs without ``eval.json``, and the arms with none. ``runs``: runs that are not in
    ``out/<arm>/seed<seed>`` (a report's archived runs), by (arm, seed); ``None``: none yet."""
    summary: dict[str, Any] = {"arms": {}, "seeds": seeds}
    if finished_only:
        arms = [a for a in arms if any(_finished(_where(out, a, s, runs), True) for s in seeds)]
    if clips is not None:
        summary["clips"] = clips
    for arm in arms:
        arm_runs = []
        for seed in seeds:
            d = _where(out, arm, seed, runs)
            if d is None or not _finished(d, finished_only):
                continue
            arm_runs.append(_run_summary(d, seed))
        summary["arms"][arm] = _arm_summary(arm_runs)
    summary["retried"] = [
        f"{arm} seed {r['seed']} ({r['attempts']} attempts)"
        for arm, s in summary["arms"].items()
        for r in s["runs"]
        if r["attempts"] > 1
    ]
    table = _summary_table(summary, seeds, clips)
    write_atomic(out / "summary.json", json.dumps(summary, indent=2))
    write_atomic(out / "summary.md", table)
    plot_compare(out, arms, seeds, out / "compare.png", finished_only, runs)
    print(table)
    return summary


def plot_compare(
    out: Path,
    arms: list[str],
    seeds: list[int],
    png: Path,
    finished_only: bool = False,
    runs: dict[tuple[str, int], Path | None] | None = None,
) -> None:
    """``compare.png``: training success, env return and episode length against env steps; per arm
    the mean and the min-max band over its seeds (``finished_only``: the runs with ``eval.json``)."""
    from matplotlib.figure import Figure  # no pyplot: a notebook's backend and figures are left alone

    from lafite_core.training.plots import WINDOW

    fig = Figure(figsize=(13, 3.6))
    axes = fig.subplots(1, 3)
    keys = [
        ("success_rate", f"training success (last {WINDOW} episodes)"),
        ("mean_env_return", "env return"),
        ("mean_episode_length", "episode length"),
    ]
    drawn = {key: False for key, _ in keys}
    for i, arm in enumerate(arms):
        done = "eval.json" if finished_only else "metrics.csv"
        dirs = [d for d in (_where(out, arm, s, runs) for s in seeds) if d is not None]
        per_seed = [_metrics(d) for d in dirs if (d / done).is_file()]
        if not per_seed:
            continue
        steps = np.array([int(r["env_steps"]) for r in max(per_seed, key=len)])
        for ax, (key, _title) in zip(axes, keys):
            arr = _curves(per_seed, key, steps)
            if np.isnan(arr).all():
                continue
            drawn[key] = True
            with warnings.catch_warnings():  # iterations before any episode ended are all-NaN: a gap in the plot
                warnings.simplefilter("ignore", RuntimeWarning)
                ax.plot(steps, np.nanmean(arr, 0), color=f"C{i}", label=arm)
                ax.fill_between(steps, np.nanmin(arr, 0), np.nanmax(arr, 0), color=f"C{i}", alpha=0.2)
    _finish_plot(fig, axes, keys, drawn, png)


def _curves(per_seed: list[list[dict[str, str]]], key: str, steps: np.ndarray) -> np.ndarray:
    """One row per seed: ``key`` of its ``metrics.csv`` rows at ``steps`` (the last value carried
    over iterations without one; NaN past the end of a shorter run)."""
    from lafite_core.training.plots import rolling_success

    curves = []
    for rows in per_seed:
        points: list[float | None]
        if key == "success_rate":
            at = dict(zip(*rolling_success(rows)[:2]))
            points = [at.get(int(r["env_steps"])) for r in rows]
        else:
            points = [float(r[key]) if r[key] != "" else None for r in rows]
        vals, last = [], np.nan
        for v in points[: len(steps)]:
            last = v if v is not None else last  # carry the last value over iterations
            vals.append(last)
        curves.append(vals + [np.nan] * (len(steps) - len(vals)))  # a shorter run: a gap
    return np.array(curves, dtype=float)


def _finish_plot(fig: Any, axes: Any, keys: list[tuple[str, str]], drawn: dict[str, bool], png: Path) -> None:
    """Titles, axes and the legend (on the first panel with a curve), then ``png`` written atomically."""
    from matplotlib.ticker import PercentFormatter

    from lafite_core.training.plots import no_episode_note, save_figure

    for ax, (key, title) in zip(axes, keys):
        if not drawn[key]:
            no_episode_note(ax)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if key == "success_rate":
            ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    legend_ax = next((ax for ax, (key, _) in zip(axes, keys) if drawn[key]), None)
    if legend_ax is not None:
        legend_ax.legend()
    fig.tight_layout()
    save_figure(fig, png)
