"""``lafite compare CONFIG``: several teachers (arms) on identical setups and seeds.

A compare config names a base config, the seeds and the arms; each arm is a set of overrides::

    base: configs/lift_oracle.yaml
    seeds: [0, 1, 2]
    set: {train.total_steps: 200000}          # applied to every arm
    arms:
      - {name: none, set: {feedback.source: none}}
      - {name: rule_oracle, set: {feedback.source: rule_oracle}}
    parallel: 1                               # (arm, seed) runs in parallel processes

:func:`load_compare` reads it into a :class:`~lafite_core.experiments.compare_spec.CompareSpec`.
Each (arm, seed) is an ordinary run directory ``OUT/<arm>/seed<seed>``; a finished one
(``eval.json`` present) is reused, an interrupted one (``resume.pt`` present, same config) is
resumed, any other unfinished one is moved aside (never deleted) and rerun: :func:`plan_runs`
decides (reading only), :func:`carry_out` does it. The runs train on an executor named in
:data:`lafite_core.experiments.executors.EXECUTORS`.

Sweeps that outlive a machine: with ``results: DIR`` (or ``--results DIR``) every finished run's
small files (``config.yaml``, ``metrics.csv``, ``eval.json``, ``wall.json``, ``code.json``; no
checkpoints) are copied to ``DIR/<arm>-s<seed>/`` (and committed to git with ``--commit``). A later
sweep on any machine reuses an archived run whose ``config.yaml`` equals the one it would train.
Runs are matched by config, not by code: ``code.json`` records the code that trained each run
(:func:`record_code`), and ``summary.md`` says when a table mixes runs of different code.
Writes ``summary.json``, ``summary.md`` (a table like the paper's Table 1) and ``compare.png``
(success, return and episode length against env steps: mean and min-max band over seeds).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any, Literal

import yaml

from lafite_core.atomic import write_atomic
from lafite_core.config import Config, ConfigError, differing_keys, flat_keys, load_config
from lafite_core.experiments.compare_spec import CompareSpec, load_compare, run_overrides
from lafite_core.experiments.executors import EXECUTORS
from lafite_core.experiments.jobs import Job, move_aside

ARCHIVED = ("config.yaml", "metrics.csv", "eval.json", "wall.json", "code.json")
"""A finished run's files that a results archive keeps (no checkpoints, logs or TensorBoard)."""


def _archived(results: Path, arm: str, seed: int) -> Path:
    return results / f"{arm}-s{seed}"


def restore_archived(results: Path, arm: str, seed: int, expected_config: str, run_dir: Path) -> bool:
    """Copy an archived finished run into ``run_dir`` when its config equals ``expected_config``."""
    src = _archived(results, arm, seed)
    if not (src / "eval.json").is_file() or not (src / "config.yaml").is_file():
        return False
    if not _finished_with(src, expected_config):
        print(f"lafite compare: {src} was trained with another config; not reused", file=sys.stderr)
        return False
    _copy_archived(src, run_dir)
    return True


def _finished_with(run_dir: Path, expected: str) -> bool:
    """Whether ``run_dir`` holds a finished run (``eval.json``) of the config ``expected``."""
    cfg = run_dir / "config.yaml"
    return (run_dir / "eval.json").is_file() and cfg.is_file() and _same_config(cfg.read_text(), expected)


def _normalized(text: str) -> dict[str, Any]:
    """A config.yaml text as the run it describes: parsed (a key added later with its default
    changes nothing), only the options the named source gets, the rules in effect, and without the
    keys that do not change what a run learns (``feedback.check``, ``feedback.max_error_rate``);
    without a teacher (``feedback.source: none``) the teacher's options, prompts and rules do not
    count; an off-policy learner's ``train.options`` and ``feedback.model`` over their defaults (an
    option left out is its default)."""
    from lafite_core.config import config_from_dict
    from lafite_core.feedback.ask_options import model_with_defaults
    from lafite_core.plugins import get_task
    from lafite_core.training.offpolicy import with_defaults

    cfg = config_from_dict(yaml.safe_load(text))
    cfg.train.options = with_defaults(cfg.train.learner, cfg.train.options)
    cfg.feedback.options, cfg.feedback.sources = cfg.feedback.source_options(), {}
    cfg.feedback.rules = dataclasses.asdict(get_task(cfg.task).with_rules(cfg.feedback.rules).rules)
    cfg.feedback.check, cfg.feedback.max_error_rate = True, 1.0
    cfg.feedback.model = model_with_defaults(cfg.feedback.model)
    if cfg.feedback.source == "none":
        cfg.feedback.options, cfg.feedback.prompts, cfg.feedback.rules = {}, {}, {}
    return flat_keys(cfg.to_dict())


def _same_config(archived: str, expected: str) -> bool:
    """Whether two config.yaml texts are the same run (:func:`_normalized`)."""
    return config_difference(archived, expected) is None


def config_difference(archived: str, expected: str) -> str | None:
    r"""How two config.yaml texts differ as runs, in words (the first differing key), or ``None``.

    Example:
        >>> a = "task: lift\nfeedback: {weight: 1.0}\n"
        >>> config_difference(a, "task: lift\nfeedback: {weight: 0.5}\n")
        'feedback.weight is 1.0 there, 0.5 here'
        >>> config_difference(a, "task: lift\nfeedback: {weight: 1.0, check: false}\n") is None
        True
    """
    try:
        a, b = _normalized(archived), _normalized(expected)
    except (ConfigError, TypeError, AttributeError, ValueError) as exc:
        return f"its config does not parse ({exc})"
    keys = differing_keys(a, b)
    if not keys:
        return None
    more = f" (and {len(keys) - 1} more key(s))" if len(keys) > 1 else ""
    return f"{keys[0]} is {a.get(keys[0])!r} there, {b.get(keys[0])!r} here{more}"


def _copy_archived(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ARCHIVED:
        if (src / name).is_file():
            write_atomic(dst / name, (src / name).read_text(encoding="utf-8"))


def _differs(archived: Path, run_dir: Path) -> bool:
    """Whether the archived run's results (``eval.json``, ``metrics.csv``) are not ``run_dir``'s."""
    for name in ("eval.json", "metrics.csv"):
        a, b = archived / name, run_dir / name
        if a.is_file() != b.is_file() or (a.is_file() and a.read_bytes() != b.read_bytes()):
            return True
    return False


def _git(cmd: list[str], cwd: Path, tries: int = 40) -> None:
    """Run ``cmd`` (a git command) in ``cwd``; wait out another process's ``index.lock`` (two sweeps
    committing into one repository at the same moment) for up to ``tries`` half-seconds."""
    import subprocess
    import time

    for attempt in range(tries):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=cwd)
        if proc.returncode == 0:
            return
        if "index.lock" not in proc.stderr or attempt == tries - 1:
            raise subprocess.CalledProcessError(proc.returncode, cmd, proc.stdout, proc.stderr)
        time.sleep(0.5)


def archive_run(results: Path, arm: str, seed: int, run_dir: Path, commit: bool) -> Path:
    """Copy a finished run's small files to ``results/<arm>-s<seed>/`` (and ``git commit`` them)."""
    import subprocess

    dst = _archived(results, arm, seed)
    paths = [dst]
    held = dst / "config.yaml"
    other = held.is_file() and not _same_config(held.read_text(), (run_dir / "config.yaml").read_text())
    if other or (held.is_file() and _differs(dst, run_dir)):
        # the archive held another config's run (a default changed since), or another run of this one
        # (trained again elsewhere): kept beside the new one, never overwritten
        aside = move_aside(dst, "other-config" if other else "replaced")
        paths.append(aside)
        what = "a run of another config" if other else "another run of this config"
        print(f"lafite compare: {dst} held {what}; moved to {aside}", file=sys.stderr)
    _copy_archived(run_dir, dst)
    ev = json.loads((run_dir / "eval.json").read_text())
    line = {"arm": arm, "seed": seed, "eval_success": ev.get("success_rate"), "episodes": ev.get("episodes")}
    write_atomic(dst / "summary.json", json.dumps(line) + "\n")
    if commit:
        msg = f"results: {results.name} {arm} seed {seed}: eval success {line['eval_success']}"
        try:
            # cwd=dst: commit in the repository that holds the results, wherever the sweep runs from
            where = [str(p.resolve()) for p in paths]
            for cmd in (["git", "add", "-A", "--", *where], ["git", "commit", "-q", "-m", msg, "--", *where]):
                _git(cmd, cwd=dst)
        except (OSError, subprocess.SubprocessError) as exc:
            said = (getattr(exc, "stderr", None) or "").strip()
            print(f"lafite compare: could not commit {dst}: {exc}{': ' + said if said else ''}", file=sys.stderr)
    return dst


def run_compare(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    results: str | os.PathLike[str] | None = None,
    commit: bool = False,
    overrides: list[str] | None = None,
    seeds: list[int] | None = None,
    executor: str = "local",
    ray_options: dict[str, Any] | None = None,
    clips: bool = False,
    report: bool = False,
) -> dict[str, Any]:
    """Run every (arm, seed) of the compare config ``path`` into ``out`` and summarise them.

    With ``clips``, one evaluation episode of each arm (its first seed with a checkpoint here) is
    recorded to ``clips/<arm>.gif`` and shown next to the table in ``summary.md``. With
    ``report``, nothing trains: the finished runs (here or archived) are summarised, each arm over
    the seeds it has (a sweep still in progress).

    ``overrides`` (``--set``) apply to every arm, after the config's own; ``seeds`` replace its
    seeds. ``executor`` names one of :data:`lafite_core.experiments.executors.EXECUTORS`: ``local``
    (this machine: in turn, or ``parallel`` processes) or ``ray``
    (:func:`lafite_core.experiments.executors.run_ray` with ``ray_options``: address, cpus_per_run,
    max_retries, storage, checkpoints).
    """
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor: expected one of {list(EXECUTORS)}, received {executor!r}")
    spec = load_compare(path, overrides or [], seeds)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    archive = Path(results) if results is not None else (Path(spec.results) if spec.results else None)
    elsewhere: dict[tuple[str, int], Path | None] = {}
    jobs = _plan_jobs(spec, out, archive, touch=not report, elsewhere=elsewhere)

    def finished(job: Job) -> None:
        if archive is not None:
            archive_run(archive, job.arm, job.seed, job.run_dir, commit)

    if report:
        print(f"lafite compare: --report: {len(jobs)} run(s) of this config not finished, left out", file=sys.stderr)
        for job in jobs:
            why = _why_left_out(job, archive)
            print(f"lafite compare: --report: {job.arm} seed {job.seed}: {why}", file=sys.stderr)
        elsewhere.update({(job.arm, job.seed): None for job in jobs})  # whatever their folders hold
        total = len(spec.arms) * len(spec.seeds)
        if jobs and len(jobs) == total and (out / "summary.json").is_file():
            print(f"lafite compare: --report: no run matches; {out / 'summary.md'} left as it was", file=sys.stderr)
            return dict(json.loads((out / "summary.json").read_text()))
        if jobs and len(jobs) == total:
            where = f"{out}" + (f" or {archive}" if archive is not None else "")
            raise ConfigError(
                f"--report: no finished run of this config in {where}; train them first (without --report)"
            )
    else:
        EXECUTORS[executor](jobs, out, finished, spec.parallel, ray_options or {})
    from lafite_core.experiments.compare_report import record_clips, summarize

    arms = [a.name for a in spec.arms]
    made = record_clips(out, arms, spec.seeds) if clips else None
    return summarize(out, arms, spec.seeds, made, finished_only=report, runs=elsewhere)


OTHER_CONFIG, INCOMPLETE = "other-config", "incomplete"
"""Why a run directory is moved aside (``<name>.<why>-<time>``, never deleted)."""


@dataclasses.dataclass(frozen=True)
class Planned:
    """What a sweep does with one (arm, seed) run: decided by :func:`plan_runs`, done by :func:`carry_out`."""

    action: Literal["reuse", "restore", "resume", "train", "reported"]
    """``reuse``: it finished here with this config; ``restore``: copy the archived run (``source``)
    here; ``resume``: train on from its ``resume.pt``; ``train``: from the start (a report leaves it
    out); ``reported`` (a report): read the archived run (``source``) of this config instead of the
    one here, finished with another config."""
    job: Job
    aside: str | None = None
    """First move ``job.run_dir`` aside (:data:`OTHER_CONFIG`: finished with another config;
    :data:`INCOMPLETE`: unfinished and not resumable)."""
    source: Path | None = None
    """The archived run that ``restore`` copies and ``reported`` reads."""
    note: str | None = None
    """Said before the action: an archived run of another config, a run that does not resume."""


def plan_runs(spec: CompareSpec, out: Path, archive: Path | None, touch: bool = True) -> list[Planned]:
    """What to do with each (arm, seed) run of ``spec`` in ``out``, from what ``out`` and ``archive``
    hold (read only). ``touch``: a sweep (``False``: a report, which moves nothing)."""
    from lafite_core.config import dump_config

    plan = []
    for arm in spec.arms:
        for seed in spec.seeds:
            cfg = load_config(spec.base, run_overrides(arm, seed))
            job = Job(arm.name, seed, out / arm.name / f"seed{seed}", dump_config(cfg))
            src = _archived(archive, arm.name, seed) if archive is not None else None
            plan.append(_classify(job, src, cfg, touch))
    return plan


def _classify(job: Job, src: Path | None, cfg: Config, touch: bool) -> Planned:
    """One run's :class:`Planned`; ``src``: its archived run, if there is an archive; ``cfg``: its
    config (``job.config_text`` parsed: what a ``resume.pt`` must have been trained with)."""
    from lafite_core.training.resume import RESUME_FILE, resume_config

    run_dir, expected = job.run_dir, job.config_text
    other = (run_dir / "eval.json").is_file() and not _finished_with(run_dir, expected)
    if other and not touch:  # a report: the archived run of this config, if there is one
        if src is not None and _finished_with(src, expected):
            return Planned("reported", job, source=src)
        return Planned("train", job)
    aside = OTHER_CONFIG if other else None
    here = run_dir.exists() and not other  # a run of another config is moved aside first
    finished, resumable = (here and (run_dir / name).is_file() for name in ("eval.json", RESUME_FILE))
    note = None
    if src is not None and not finished and not resumable:
        if _finished_with(src, expected):
            return Planned("restore", job, aside, src)
        if (src / "eval.json").is_file() and (src / "config.yaml").is_file():
            note = f"{src} was trained with another config; not reused"
    if finished:
        return Planned("reuse", job)
    if resumable:
        try:
            resume_config(run_dir, cfg)
        except ConfigError as exc:
            note = f"{job.arm} seed {job.seed}: not resumable ({exc})"
        else:
            return Planned("resume", job)
    return Planned("train", job, INCOMPLETE if here and touch else aside, note=note)


def carry_out(
    plan: list[Planned], archive: Path | None, elsewhere: dict[tuple[str, int], Path | None] | None = None
) -> list[Job]:
    """Do what ``plan`` says (move aside, restore from ``archive``), one line each on stderr; the
    runs to train (a report's: those it leaves out). ``elsewhere`` gets the runs reported from the archive."""
    jobs = []
    for p in plan:
        who = f"{p.job.arm} seed {p.job.seed}"
        if p.aside == OTHER_CONFIG:
            _say(f"{who}: finished earlier with another config, moved to {move_aside(p.job.run_dir, p.aside)}")
        if p.note:
            _say(p.note)
        if p.aside == INCOMPLETE:
            _say(f"{who}: unfinished run moved to {move_aside(p.job.run_dir, p.aside)}")
        if p.action in ("restore", "reported"):
            assert p.source is not None  # (both name the archived run)
            if p.action == "restore":
                _copy_archived(p.source, p.job.run_dir)
                _say(f"{who}: finished earlier ({archive}), reused")
            else:
                if elsewhere is not None:
                    elsewhere[(p.job.arm, p.job.seed)] = p.source
                _say(f"{who}: reported from {p.source}")
        elif p.action == "reuse":
            _say(f"{who}: finished earlier, reused")
        else:
            if p.action == "resume":
                _say(f"{who}: interrupted earlier, resuming")
            jobs.append(p.job)
    return jobs


def _say(line: str) -> None:
    print(f"lafite compare: {line}", file=sys.stderr)


def _plan_jobs(
    spec: CompareSpec,
    out: Path,
    archive: Path | None,
    touch: bool = True,
    elsewhere: dict[tuple[str, int], Path | None] | None = None,
) -> list[Job]:
    """The (arm, seed) runs still to train: finished ones (here or archived) are reused, interrupted
    ones resume, a finished run with another config or an unfinished one is moved aside. Without
    ``touch`` (a report) nothing is moved: a sweep running in ``out`` is left alone, and where
    ``out`` holds a run finished with another config, the archived run of this config (if any)
    is recorded in ``elsewhere`` for the report to read instead."""
    return carry_out(plan_runs(spec, out, archive, touch), archive, elsewhere)


def _why_left_out(job: Job, archive: Path | None) -> str:
    """Why a report leaves a run out: which key differs from a finished run's, or that none finished."""
    from lafite_core.training.resume import RESUME_FILE

    for where in (job.run_dir, _archived(archive, job.arm, job.seed) if archive is not None else None):
        if where is not None and (where / "eval.json").is_file() and (where / "config.yaml").is_file():
            diff = config_difference((where / "config.yaml").read_text(), job.config_text)
            return f"{where} finished with another config: {diff}"
    if (job.run_dir / RESUME_FILE).is_file():
        return "interrupted, not finished (rerun without --report to resume it)"
    return "not trained yet"
