"""The ``lafite`` command line."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from datetime import datetime
from pathlib import Path

from lafite_core.config import Config, ConfigError, load_config
from lafite_core.envs.render import RenderError
from lafite_core.experiments.fingerprint import record_code
from lafite_core.feedback.sources import TeacherUnavailable
from lafite_core.plugins import PluginError, collect_registry, make_plugin_manager
from lafite_core.training.resume import usable_dir


def _default_out(cfg_path: str | None, source: str) -> Path:
    stem = Path(cfg_path).stem if cfg_path else "run"
    return Path("runs") / f"{stem}-{source}-{datetime.now():%Y%m%d-%H%M%S}"


def _holds_run(out: Path) -> bool:
    """Whether ``out`` holds a run to continue: a checkpoint, or metrics rows past the header (else start anew)."""
    if (out / "resume.pt").exists():
        return True
    metrics = out / "metrics.csv"
    if not metrics.is_file():
        return False
    with open(metrics, encoding="utf-8") as fh:
        return sum(1 for _ in fh) > 1


def _on_start(args: argparse.Namespace, cfg: Config, run: Path) -> None:
    """The config checked: a run of the built-in defaults says what they are; ``code.json``."""
    if args.config is None and not args.resume:
        sets = f" with {len(args.set)} --set" if args.set else ""
        what = f"task {cfg.task}, teacher {cfg.feedback.source}, {cfg.train.total_steps:,} env steps"
        print(f"lafite: no config file: the built-in defaults{sets}: {what}", file=sys.stderr)
    record_code(run)


def cmd_train(args: argparse.Namespace) -> int:
    from lafite_core.training.resume import resume_config
    from lafite_core.training.train import train

    if args.resume:
        if not args.out:
            raise ConfigError("--resume needs --out DIR: the run directory to continue")
        out = Path(args.out)
        given = load_config(args.config or out / "config.yaml", args.set or []) if (args.config or args.set) else None
        cfg = resume_config(out, given, "the config" if args.config else "the --set")
        done = load_config(out / "config.yaml").train.total_steps
        if (out / "eval.json").is_file() and cfg.train.total_steps <= done:
            print(
                f"lafite: {out} is a finished run ({done} env steps, evaluated: eval.json); nothing to do. "
                f"To train it longer: lafite train --out {out} --resume --set train.total_steps=<more than {done}>",
                file=sys.stderr,
            )
            return 0
    else:
        cfg = load_config(args.config, args.set or [])
        out = usable_dir(args.out or _default_out(args.config, cfg.feedback.source))
        if _holds_run(out):
            raise ConfigError(
                f"--out {out}: already holds a run (metrics.csv); continue it with --resume or choose another directory"
            )
    started = functools.partial(_on_start, args, cfg)
    result = train(cfg, out, progress=not args.no_progress, resume=args.resume, on_start=started)
    last = result.final_metrics.get("iteration", "none")
    if result.outcome == "interrupted":
        how = (
            f"resume with: lafite train --out {out} --resume"
            if result.resumable
            else "no iteration had finished, so there is nothing to resume; start it again"
        )
        print(f"lafite: interrupted by {result.reason} after iteration {last}; {how}", file=sys.stderr)
        return 143 if result.reason == "SIGTERM" else 130
    errors = result.teacher_errors
    teacher = f"; teacher errors: {errors} (first: {result.first_teacher_error})" if errors else ""
    if result.outcome in ("stopped", "failing"):
        from lafite_core.training.resume import RESUME_FILE

        resumable = result.resumable or (out / RESUME_FILE).is_file()  # a person's quit saves one too
        how = f"resume with: lafite train --out {out} --resume" if resumable else f"logs in {out}"
        print(f"lafite: stopped ({result.reason}) after iteration {last}; {how}", file=sys.stderr)
        return 3 if result.resumable else 0
    ev = result.eval
    if ev is not None and not ev.get("episodes"):
        print(f"lafite: trained; no evaluation (eval.episodes: 0){teacher}; results in {out}", file=sys.stderr)
    elif ev is not None:
        print(
            f"lafite: eval success {ev['success_rate']:.1%} over {ev['episodes']} episodes, "
            f"mean length {ev['mean_episode_length']:.1f}{teacher}; results in {out}",
            file=sys.stderr,
        )
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from lafite_core.training.saved_runs import evaluate_run, video_run

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, received {args.episodes}")
    if args.video is not None:
        res = video_run(args.run_dir, args.video or None, args.episodes or 3, stochastic=args.stochastic)
        wins = sum(r["success"] for r in res["episodes"])
        print(
            f"lafite: {res['path']}: {len(res['episodes'])} episodes ({wins} successful), {res['frames']} frames",
            file=sys.stderr,
        )
        return 0
    result = evaluate_run(args.run_dir, args.episodes, output=args.output, stochastic=args.stochastic)
    summary = {k: v for k, v in result.items() if k not in ("per_episode", "path")}
    print(json.dumps(summary, indent=2))
    print(f"lafite: wrote {result['path']}", file=sys.stderr)
    return 0


def plugins_report() -> dict:
    from lafite_core.options import declared_options

    pm = make_plugin_manager()
    registry = collect_registry(pm)
    plugins = []
    versions = getattr(pm, "lafite_versions", {})
    for name, plugin in pm.list_name_plugin():
        registered = registry.by_plugin(name)
        plugins.append(
            {
                "name": name,
                "status": "active",
                "version": versions.get(name, "unknown"),
                "module": getattr(plugin, "__name__", repr(plugin)),
                "registers": {k: sorted(v) for k, v in sorted(registered.items())},
            }
        )
    for p in getattr(pm, "lafite_inactive", []):
        entry = {"name": p.name, "status": "inactive", "version": versions.get(p.name, "unknown")}
        plugins.append({**entry, "reason": p.reason, "install": p.install})
    return {
        "plugins": sorted(plugins, key=lambda p: p["name"]),
        "sources": sorted(registry.sources),
        "tasks": sorted(registry.tasks),
        "gym_ids": {name: registry.tasks[name].env_id for name in sorted(registry.tasks)},
        "tools": sorted(registry.tools),
        "schedulers": sorted(registry.schedulers),
        "models": sorted(registry.models),
        "learners": sorted(registry.learners),
        "options": {  # each source's, scheduler's and model's declared options (None: not declared)
            "sources": {n: declared_options(f) for n, f in sorted(registry.sources.items())},
            "schedulers": {n: declared_options(f) for n, f in sorted(registry.schedulers.items())},
            "models": {n: declared_options(f) for n, f in sorted(registry.models.items())},
        },
    }


def cmd_plugins(args: argparse.Namespace) -> int:
    report = plugins_report()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    ids = report["gym_ids"]
    for p in report["plugins"]:
        if p["status"] == "active":
            names = {k: [f"{n} ({ids[n]})" if k == "tasks" else n for n in v] for k, v in p["registers"].items()}
            what = "; ".join(f"{k}: {', '.join(v)}" for k, v in names.items()) or "hooks only"
            print(f"{p['name']:<16} active    {p['version']:<14} {what}")
        else:
            fix = f"  -> {p['install']}" if p.get("install") else ""
            print(f"{p['name']:<16} inactive  {p['version']:<14} {p['reason']}{fix}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from lafite_core.experiments.compare import run_compare
    from lafite_core.experiments.jobs import CompareInterrupted

    out = usable_dir(args.out or Path("runs") / f"compare-{Path(args.config).stem}")
    if args.executor != "ray" and (args.address or args.cpus_per_run or args.storage != "auto"):
        raise ConfigError("--address, --cpus-per-run and --storage need --executor ray")
    ray_options = {
        "address": args.address,
        "cpus_per_run": args.cpus_per_run,
        "max_retries": args.max_retries,
        "storage": args.storage,
        "checkpoints": args.checkpoints,
    }
    try:
        run_compare(
            args.config,
            out,
            results=args.results,
            commit=args.commit,
            overrides=args.set or [],
            seeds=args.seeds,
            executor=args.executor,
            ray_options=ray_options,
            clips=args.clips,
            report=args.report,
        )
    except CompareInterrupted as exc:
        print(f"lafite: {exc}; rerun `lafite compare {args.config} --out {out}` to resume", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        if type(exc).__name__ != "SweepFailed":
            raise
        print(f"lafite: {exc}; rerun the same command to retry them (finished runs are reused)", file=sys.stderr)
        return 1
    print(f"lafite: summary.md, summary.json and compare.png in {out}", file=sys.stderr)
    return 0


def cmd_judge_bench(args: argparse.Namespace) -> int:
    from lafite_core.experiments.judge_bench import run_judge_bench

    out = usable_dir(args.out or Path("runs") / f"judge-bench-{args.task}")
    run_judge_bench(
        args.task,
        args.source,
        out,
        args.episodes,
        args.seed,
        args.transitions,
        args.limit,
        args.tolerance,
        decisive=args.decisive,
        neutral=args.neutral,
        model=args.model,
        model_answers=tuple(args.model_answers or ()),
        advice=args.advice,
    )
    made = "judge_bench.md, judge_bench.json, judge_bench.png" + ("" if args.transitions else " and transitions.jsonl")
    print(f"lafite: {made} in {out}", file=sys.stderr)
    return 0


def cmd_new_plugin(args: argparse.Namespace) -> int:
    from lafite_core.scaffold import new_plugin

    try:
        root = new_plugin(args.name, args.kind, usable_dir(args.dir, "--dir"))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    print(f"lafite: wrote {root}; next: pip install -e {root} && lafite plugins")
    return 0


def _add_train_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``lafite train``: its config, ``--set`` overrides, run directory and ``--resume``."""
    p = sub.add_parser("train", help="train a policy (PPO, SAC, TQC, CrossQ) with a teacher, then evaluate and plot")
    p.add_argument("config", nargs="?", help="YAML config (e.g. configs/lift_oracle.yaml)")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a config key, e.g. train.total_steps=4000"
    )
    p.add_argument("--out", help="run directory (default runs/<config>-<source>-<time>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--resume", action="store_true", help="continue the interrupted run in --out from its last iteration"
    )
    p.set_defaults(func=cmd_train)


def _add_eval_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``lafite eval``: re-evaluate a saved run, or record it on video."""
    p = sub.add_parser("eval", help="re-evaluate a saved run")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, help="episodes (default: the run's eval.episodes; 3 with --video)")
    video = "write the evaluation episodes as a video instead (.mp4 or .gif; default RUN_DIR/eval.mp4)"
    p.add_argument("--video", nargs="?", const="", metavar="PATH", help=video)
    output = "where the results go (default RUN_DIR/eval-<checkpoint>-<N>ep.json; the training's eval.json is kept)"
    p.add_argument("--output", metavar="PATH", help=output)
    sampled = "sample the policy's actions (seeded with eval.seed) instead of its mean; writes ...ep-stochastic.json"
    p.add_argument("--stochastic", action="store_true", help=sampled)
    p.set_defaults(func=cmd_eval)


def _add_compare_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``lafite compare``: the sweep's options, then the Ray executor's."""
    p = sub.add_parser("compare", help="run several teachers (arms) on identical setups and seeds")
    p.add_argument("config", help="compare config (e.g. configs/compare_lift.yaml)")
    p.add_argument("--out", help="sweep directory (default runs/compare-<config>); rerun it to resume")
    p.add_argument(
        "--results",
        help="archive each finished run's small files in RESULTS/<arm>-s<seed>/ and reuse archived runs "
        "(a sweep that continues on another machine); overrides the config's `results:`",
    )
    p.add_argument("--commit", action="store_true", help="git-commit each archived run (with --results)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key in every arm (repeatable)")
    p.add_argument("--seeds", type=int, nargs="+", help="seeds to run instead of the config's")
    p.add_argument("--executor", default="local", choices=["local", "ray"], help="where the runs execute")
    p.add_argument("--report", action="store_true", help="train nothing: summarise the finished runs only")
    p.add_argument(
        "--clips", action="store_true", help="record one evaluation episode per arm (clips/<arm>.gif) into summary.md"
    )
    p.add_argument("--address", help="Ray cluster: auto, ray://HOST:10001 or HOST:6379 (default: a local Ray)")
    p.add_argument("--cpus-per-run", type=int, help="CPUs a run asks Ray for (default: env workers + 1)")
    p.add_argument("--max-retries", type=int, default=2, help="Ray retries of a run whose node died (default 2)")
    p.add_argument(
        "--storage",
        default="auto",
        choices=["auto", "shared", "driver"],
        help="shared: every node sees --out (runs resume there); driver: files come back when a run ends",
    )
    p.add_argument("--checkpoints", action="store_true", help="with --storage driver: bring checkpoints back too")
    p.set_defaults(func=cmd_compare)


def _add_judge_bench_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``lafite judge-bench``: the task, the teachers to score and the transitions."""
    p = sub.add_parser("judge-bench", help="score teachers against the oracle on a fixed set of transitions")
    p.add_argument("--task", default="lift")
    p.add_argument(
        "--source",
        action="append",
        required=True,
        metavar="[LABEL=]NAME[ YAML]",
        help="a teacher, e.g. rule_oracle or 'noisy=rule_oracle {mistake: 0.2}' (repeatable)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=100,
        help="episodes collected (scripted, perturbed, random, reversed; default 100)",
    )
    p.add_argument(
        "--decisive",
        type=int,
        default=240,
        help="decisive transitions kept, balanced by phase and verdict (default 240; 0: every transition)",
    )
    p.add_argument("--neutral", type=int, default=60, help="the oracle's neutral transitions kept (default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--transitions", help="score on a saved transitions.jsonl instead of collecting")
    p.add_argument("--limit", type=int, help="use only the first N transitions")
    p.add_argument(
        "--tolerance",
        help="teachers.json of benchmarks/teachers.py: also report the eval success each accuracy implies "
        "on its error-tolerance curve (arms k4, eps0.1, ...)",
    )
    p.add_argument(
        "--model",
        metavar="NAME[ YAML]",
        help="also the learning curve of this feedback model (e.g. ensemble) on each teacher's answers",
    )
    p.add_argument(
        "--model-answers",
        type=int,
        nargs="+",
        metavar="N",
        help="answer counts of the model's curve (default 50 100 200 500 1000 2000)",
    )
    p.add_argument(
        "--advice",
        action="store_true",
        help="ask the teachers for corrective advice too (feedback.advice) and score it per axis against the oracle's",
    )
    p.add_argument("--out", help="output directory (default runs/judge-bench-<task>)")
    p.set_defaults(func=cmd_judge_bench)


def _add_plugin_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``lafite new-plugin`` and ``lafite plugins``."""
    p = sub.add_parser("new-plugin", help="write a ready-to-install plugin package")
    p.add_argument("name", help="plugin name, e.g. my_teacher")
    p.add_argument("--kind", default="source", choices=["source", "scheduler", "tool", "describer", "parser"])
    p.add_argument("--dir", default=".", help="folder to write it in (default: here)")
    p.set_defaults(func=cmd_new_plugin)
    p = sub.add_parser("plugins", help="list plugins, their status and what they register")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_plugins)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lafite", description="Teach RL robots with LLM, human or scripted feedback.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train_parser(sub)
    _add_eval_parser(sub)
    _add_compare_parser(sub)
    _add_judge_bench_parser(sub)
    _add_plugin_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, PluginError, TeacherUnavailable, RenderError) as exc:
        print(f"lafite: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lafite: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
