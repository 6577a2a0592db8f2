"""Throughput: stock robosuite vs Lafite's fast physics vs MuJoCo's floor, then vectorised and PPO training.

    python benchmarks/throughput.py                     # everything below (~10 min on 2 cores)
    python benchmarks/throughput.py --parts step        # only the per-task step table
    python benchmarks/throughput.py --full-run          # also time a 200k-step Lift oracle run (fast)

Parts (all in one run, so the ratios compare like with like on the same machine state):

- ``step``: per task, ms per control step of stock robosuite (``env.physics: robosuite``), of the
  fast path, and of the physics floor (25 x ``mj_step`` from the same states); ratios.
- ``vector``: bare vectorised stepping (16 envs, ``env.workers: auto``), stock vs fast, with and
  without ``env.stagger``, against workers x one env alone. Where the rest goes is measured, not
  guessed: envs-per-worker stepped round-robin in one process (cache effects), two independent
  processes at once (what the machine gives two busy processes), and the main process's share.
- ``train``: PPO training env-steps/s (16 envs x 32 steps), stock vs fast, without a teacher and
  with the rule oracle, with the collection/update split from ``metrics.csv``.
- ``render``: PPO training env-steps/s with the oracle (fast, 16 envs) with rendering off (the
  default: no renderer exists, the step path only checks a flag), and with ``env.render`` at
  128 x 128 and 256 x 256 (what a browser or vision teacher costs); off and on alternate twice, so
  a drifting machine load shows as the spread between the two "off" measurements.
- ``learners``: the learners of ``lafite train`` as their Lift oracle configs ship them
  (``configs/lift_oracle.yaml``: PPO; ``configs/lift_oracle_offpolicy.yaml``: SAC, and the same with
  ``critic_anchor`` and with TQC), env steps and gradient steps per second, from the ``metrics.csv``
  rows after the off-policy warm-up (``learning_starts``).
- ``gradient``: milliseconds per gradient step of each off-policy learner (``GRADIENT_NETS``: the
  shipped 256-unit networks, and CrossQ's own wide critics) at the shipped batch size (128), one
  thread, on Lift's real observations (a replay buffer filled by one fast-physics env), and what the
  gradient steps alone of a 200k-env-step run cost at the shipped 0.5 per env step.
- ``accounting``: where a Lift run's time goes, part by part, in the learner and in the workers
  (:mod:`learner_timing`), with each ``--account-teachers`` at each ``--account-envs``, bare
  stepping of the same envs and workers before the first run and after each; ``--account-groups 1 2``
  also with ``env.groups: 2`` (the learner's work overlapped with stepping); ``--account-abba`` the
  runs again in reverse order, so the machine's drift favours neither. docs/physics.md, "Where the
  learner's time goes".
- ``--full-run``: wall time of ``lafite train configs/lift_oracle.yaml`` at 200k steps (fast), split
  into collection (env stepping + feedback) and PPO update.

Prints tables and writes ``benchmarks/out/throughput.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TASKS = ["lift", "stack", "door", "pick_place_can", "nut_assembly_square"]


def _ms_per_step(task: str, physics: str, steps: int) -> tuple[float, float]:
    """(ms per env step, ms per 25 x mj_step from the same states)."""
    import mujoco

    from lafite_core.envs.panda_env import PandaTaskEnv

    env = PandaTaskEnv(task, physics=physics)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(10):  # warm-up (numba kernel load, caches)
        env.step(rng.uniform(-1, 1, 4))
    t = 0.0
    floor, snapshots = 0.0, 0
    n_sub = int(env._env.control_timestep / env._env.model_timestep)
    for i in range(steps):
        a = rng.uniform(-1, 1, 4)
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        t += time.perf_counter() - t0
        if i % 20 == 0:  # the floor: MuJoCo alone, stepping a copy of this state with its controls
            m = env._env.sim.model._model
            d = mujoco.MjData(m)
            mujoco.mj_copyData(d, m, env._env.sim.data._data)
            t0 = time.perf_counter()
            for _ in range(n_sub):
                mujoco.mj_step(m, d)
            floor += time.perf_counter() - t0
            snapshots += 1
        if term or trunc:
            env.reset()
    env.close()
    return 1e3 * t / steps, 1e3 * floor / snapshots


def part_step(steps: int) -> list[dict]:
    rows = []
    for task in TASKS:
        stock, floor_a = _ms_per_step(task, "robosuite", steps)
        fast, floor_b = _ms_per_step(task, "fast", steps)
        floor = min(floor_a, floor_b)
        rows.append(
            {
                "task": task,
                "stock_ms": stock,
                "fast_ms": fast,
                "floor_ms": floor,
                "speedup": stock / fast,
                "fast_over_floor": fast / floor,
            }
        )
    print(f"\n{'task':<22}{'stock ms':>10}{'fast ms':>10}{'floor ms':>10}{'fast/stock':>12}{'fast/floor':>12}")
    for r in rows:
        print(
            f"{r['task']:<22}{r['stock_ms']:>10.2f}{r['fast_ms']:>10.2f}{r['floor_ms']:>10.2f}"
            f"{r['speedup']:>11.1f}x{r['fast_over_floor']:>11.2f}x"
        )
    return rows


def _round_robin(physics: str, n_envs: int, steps: int, queue: mp.Queue | None = None, barrier=None) -> float:
    """Env-steps/s of ``n_envs`` envs stepped in turn in this process (no pipes)."""
    from lafite_core.envs.panda_env import PandaTaskEnv

    envs = [PandaTaskEnv("lift", physics=physics) for _ in range(n_envs)]
    rng = np.random.default_rng(0)
    for i, e in enumerate(envs):
        e.reset(seed=i)
        for _ in range(5):
            e.step(rng.uniform(-1, 1, 4))
    rounds = max(1, steps // n_envs)
    if barrier is not None:
        barrier.wait()  # the processes step at the same time, not one after the other's start-up
    t0 = time.perf_counter()
    for _ in range(rounds):
        for e in envs:
            _, _, term, trunc, _ = e.step(rng.uniform(-1, 1, 4))
            if term or trunc:
                e.reset()
    rate = rounds * n_envs / (time.perf_counter() - t0)
    for e in envs:
        e.close()
    if queue is not None:
        queue.put(rate)
    return rate


def _concurrent(physics: str, n_envs: int, steps: int, procs: int) -> float:
    """Total env-steps/s of ``procs`` independent processes, each stepping ``n_envs`` envs in turn."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    barrier = ctx.Barrier(procs)
    ps = [ctx.Process(target=_round_robin, args=(physics, n_envs, steps, q, barrier)) for _ in range(procs)]
    for p in ps:
        p.start()
    rates = [q.get(timeout=1200) for _ in ps]
    for p in ps:
        p.join()
    return float(sum(rates))


def _vector(physics: str, num_envs: int, steps: int, stagger: bool) -> dict:
    from lafite_core.envs.vector_env import PandaVectorEnv

    venv = PandaVectorEnv({"task": "lift", "physics": physics}, num_envs, "auto", stagger=stagger)
    rng = np.random.default_rng(0)
    try:
        venv.reset(seed=0)
        for _ in range(5):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        n = max(1, steps // num_envs)
        t0 = time.perf_counter()
        for _ in range(n):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        return {"steps_per_s": n * num_envs / (time.perf_counter() - t0), "workers": venv.workers}
    finally:
        venv.close()


def part_vector(num_envs: int, steps: int) -> dict:
    from lafite_core.envs.vector_env import resolve_workers

    workers = resolve_workers("auto", num_envs)
    per_worker = num_envs // workers
    out: dict = {"num_envs": num_envs, "workers": workers}
    for physics in ("robosuite", "fast"):
        s = steps if physics == "fast" else max(num_envs * 20, steps // 6)
        one = _round_robin(physics, 1, s // 4)
        rr = _round_robin(physics, per_worker, s // 2)
        conc = _concurrent(physics, per_worker, s // 2, workers)
        vec = _vector(physics, num_envs, s, stagger=False)["steps_per_s"]
        vec_st = _vector(physics, num_envs, s, stagger=True)["steps_per_s"]
        out[physics] = {
            "one_env": one,
            "round_robin_per_worker": rr,
            "independent_processes": conc,
            "vector": vec,
            "vector_stagger": vec_st,
            "vector_vs_workers_x_one": vec / (workers * one),
            "round_robin_vs_one": rr / one,
            "machine_scaling": conc / (workers * rr),
            "pipes_and_main_process": vec / conc,
        }
    print(f"\nvectorised Lift, {num_envs} envs in {workers} workers (env-steps/s)")
    print(f"{'':<44}{'stock':>10}{'fast':>10}")
    labels = [
        ("one env alone", "one_env", "{:.0f}"),
        (f"{per_worker} envs in turn, one process", "round_robin_per_worker", "{:.0f}"),
        (f"{workers} such processes at once (sum)", "independent_processes", "{:.0f}"),
        ("vector env", "vector", "{:.0f}"),
        ("vector env, stagger", "vector_stagger", "{:.0f}"),
        ("vector / (workers x one env)", "vector_vs_workers_x_one", "{:.0%}"),
        ("  of which: envs in turn / one env", "round_robin_vs_one", "{:.0%}"),
        ("  of which: machine, 2 busy processes", "machine_scaling", "{:.0%}"),
        ("  of which: pipes + main process", "pipes_and_main_process", "{:.0%}"),
    ]
    for label, key, fmt in labels:
        print(f"{label:<44}{fmt.format(out['robosuite'][key]):>10}{fmt.format(out['fast'][key]):>10}")
    return out


def _train(
    physics: str,
    source: str,
    steps: int,
    stagger: bool = False,
    config: str | None = None,
    render: dict | None = None,
) -> dict:
    from lafite_core.config import config_from_dict, load_config
    from lafite_core.training.train import train

    if config:
        cfg = load_config(config, [f"env.physics={physics}", f"train.total_steps={steps}"])
    else:
        cfg = config_from_dict(
            {
                "env": {"num_envs": 16, "physics": physics, "stagger": stagger, "render": render or {}},
                "feedback": {"source": source},
                "train": {"total_steps": steps},
                "eval": {"episodes": 0},
            }
        )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        train(cfg, d, progress=False, evaluate_after=config is not None)
        wall = time.perf_counter() - t0
        rows = list(csv.DictReader(open(Path(d) / "metrics.csv")))
        ev = json.loads((Path(d) / "eval.json").read_text()) if (Path(d) / "eval.json").exists() else None
    steps_done, per_iter = int(rows[-1]["env_steps"]), int(rows[0]["env_steps"])
    rows = rows[1:] or rows  # the first iteration includes worker start-up
    collect = sum(float(r["collect_s"]) for r in rows)
    learn = sum(float(r["learn_s"]) for r in rows)
    return {
        "steps_per_s": len(rows) * per_iter / (collect + learn),
        "collect_share": collect / (collect + learn),
        "learn_share": learn / (collect + learn),
        "wall_s": wall,
        "env_steps": steps_done,
        "eval_success": ev["success_rate"] if ev else None,
    }


def part_train(steps: int) -> dict:
    out = {}
    for physics in ("robosuite", "fast"):
        s = steps if physics == "fast" else max(1024, steps // 4)
        for source in ("none", "rule_oracle"):
            out[f"{physics}/{source}"] = _train(physics, source, s)
    out["fast/rule_oracle/stagger"] = _train("fast", "rule_oracle", steps, stagger=True)
    print("\nPPO training, Lift, 16 envs x 32 steps per iteration")
    print(f"{'run':<30}{'env-steps/s':>12}{'collect':>10}{'update':>10}")
    for k, r in out.items():
        print(f"{k:<30}{r['steps_per_s']:>12.0f}{r['collect_share']:>10.0%}{r['learn_share']:>10.0%}")
    out["oracle_fast_vs_stock"] = out["fast/rule_oracle"]["steps_per_s"] / out["robosuite/rule_oracle"]["steps_per_s"]
    out["none_fast_vs_stock"] = out["fast/none"]["steps_per_s"] / out["robosuite/none"]["steps_per_s"]
    print(f"{'training with oracle, fast / stock':<30}{out['oracle_fast_vs_stock']:>11.1f}x")
    print(f"{'training, no teacher, fast / stock':<30}{out['none_fast_vs_stock']:>11.1f}x")
    return out


def _learner_speed(config: str, steps: int, overrides: tuple[str, ...] = ()) -> dict:
    """Env steps and gradient steps per second of one short run of ``config`` (Lift, the oracle)."""
    from lafite_core.config import load_config
    from lafite_core.training.train import train

    cfg = load_config(config, [f"train.total_steps={steps}", "eval.episodes=0", *overrides])
    offpolicy = cfg.train.learner != "ppo"
    with tempfile.TemporaryDirectory() as d:
        train(cfg, d, progress=False, evaluate_after=False)
        rows = list(csv.DictReader(open(Path(d) / "metrics.csv")))
    # the rows after the first (worker start-up) and, for SAC, after its warm-up (no gradient step yet)
    first = 1
    if offpolicy:
        first = next(i for i, r in enumerate(rows) if i >= 1 and int(rows[i - 1]["gradient_steps"]) > 0)
    kept, before = rows[first:], rows[first - 1]
    if offpolicy:
        grad_steps = int(kept[-1]["gradient_steps"]) - int(before["gradient_steps"])
    else:
        alg = cfg.train.rsl_rl["algorithm"]
        grad_steps = len(kept) * alg["num_learning_epochs"] * alg["num_mini_batches"]
    seconds = sum(float(r["collect_s"]) + float(r["learn_s"]) for r in kept)
    env_steps = int(kept[-1]["env_steps"]) - int(before["env_steps"])
    rows = kept
    return {
        "learner": cfg.train.learner,
        "num_envs": cfg.env.num_envs,
        "env_steps_per_s": env_steps / seconds,
        "gradient_steps_per_s": grad_steps / seconds,
        "collect_share": sum(float(r["collect_s"]) for r in rows) / seconds,
        "rows": len(rows),
    }


def part_learners(steps: int) -> dict:
    sac = "configs/lift_oracle_offpolicy.yaml"
    out = {
        "ppo": _learner_speed("configs/lift_oracle.yaml", steps),
        "sac": _learner_speed(sac, steps),
        "sac_anchor": _learner_speed(sac, steps, ("train.options.critic_anchor=true",)),
        "tqc": _learner_speed(sac, steps, ("train.learner=tqc",)),
    }
    print("\nLearners, Lift with the oracle, as their configs ship them")
    print(f"{'learner':<10}{'envs':>6}{'env-steps/s':>13}{'gradient steps/s':>18}{'collect':>9}")
    for k, r in out.items():
        g = r["gradient_steps_per_s"]
        print(f"{k:<10}{r['num_envs']:>6}{r['env_steps_per_s']:>13.0f}{g:>18.0f}{r['collect_share']:>9.0%}")
    return out


GRADIENT_NETS: dict[str, tuple[str, dict]] = {
    "sac": ("sac", {"net_arch": [256, 256]}),
    "tqc": ("tqc", {"net_arch": [256, 256]}),
    "crossq": ("crossq", {"net_arch": [256, 256]}),
    "crossq_qf512": ("crossq", {"net_arch": {"pi": [256, 256], "qf": [512, 512]}}),
    "crossq_qf1024": ("crossq", {"net_arch": {"pi": [256, 256], "qf": [1024, 1024]}}),
}
"""The networks timed by ``--parts gradient``: the shipped config's 256-unit networks for each
learner, and CrossQ with wider critics (sb3-contrib's default is 1,024 units)."""


def part_gradient(reps: int, batch_size: int = 128) -> dict:
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from lafite_core.envs.panda_env import PandaTaskEnv
    from lafite_core.training.offpolicy import algorithm_class

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as lafite train runs the learner
    out: dict = {}
    try:
        for name, (learner, nets) in GRADIENT_NETS.items():
            model = algorithm_class(learner)(
                "MlpPolicy",
                DummyVecEnv([lambda: PandaTaskEnv("lift")]),
                learning_starts=1000,
                buffer_size=5000,
                batch_size=batch_size,
                policy_kwargs=nets,
                device="cpu",
                seed=0,
            )
            model.learn(1000)  # fills the replay buffer; no gradient step yet
            model.train(gradient_steps=5, batch_size=batch_size)  # warm-up (allocations)
            t0 = time.perf_counter()
            model.train(gradient_steps=reps, batch_size=batch_size)
            ms = (time.perf_counter() - t0) / reps * 1e3
            out[name] = {"learner": learner, "policy_kwargs": nets, "ms_per_gradient_step": ms}
    finally:
        torch.set_num_threads(threads)
    sac = out["sac"]["ms_per_gradient_step"]
    print(f"\nOff-policy gradient steps, Lift, batch {batch_size}, one thread ({reps} steps each)")
    print(f"{'learner':<15}{'ms / gradient step':>20}{'vs sac':>8}{'200k env steps at 0.5 (min)':>30}")
    for name, r in out.items():
        r["vs_sac"] = r["ms_per_gradient_step"] / sac
        r["min_per_200k_env_steps"] = r["ms_per_gradient_step"] * 100_000 / 1e3 / 60
        print(f"{name:<15}{r['ms_per_gradient_step']:>20.1f}{r['vs_sac']:>8.1f}{r['min_per_200k_env_steps']:>30.0f}")
    return out


def part_render(steps: int) -> dict:
    sizes = {"off": None, "128x128": {"width": 128, "height": 128}, "256x256": {"width": 256, "height": 256}}
    runs: dict[str, list[float]] = {k: [] for k in sizes}
    for _ in range(2):
        for name, render in sizes.items():
            runs[name].append(_train("fast", "rule_oracle", steps, render=render)["steps_per_s"])
    off = float(np.mean(runs["off"]))
    print("\nPPO training with the oracle, Lift, fast physics, 16 envs: rendering off vs env.render")
    print(f"{'env.render':<14}{'env-steps/s (two runs)':>26}{'vs off':>10}")
    out: dict = {}
    for name, rates in runs.items():
        out[name] = {"steps_per_s": rates, "mean": float(np.mean(rates)), "vs_off": float(np.mean(rates)) / off}
        print(f"{name:<14}{', '.join(f'{r:.0f}' for r in rates):>26}{out[name]['vs_off']:>10.2f}")
    spread = abs(runs["off"][0] - runs["off"][1]) / off
    out["off_spread"] = spread
    print(f"spread between the two 'off' runs (machine noise): {spread:.1%}")
    return out


ACCOUNT_TEACHERS = {
    "none": None,
    "rule_oracle": None,
    "llm_0.05s": 0.05,
    "llm_0.5s": 0.5,
    "llm_0.05s_async": 0.05,
    "llm_0.5s_async": 0.5,
}
"""The teachers accounted: none, the rule oracle, and ``llm_openai`` as ``configs/lift_openai.yaml``
ships it against a loopback stand-in server (``lafite_rule_oracle.text_server``, a separate
process per latency) answering in 0.05 s and 0.5 s; ``_async``: with ``feedback.asynchronous``."""


def _account_cfg(teacher: str, num_envs: int, steps: int, url: str | None, groups: int = 1) -> Any:
    import yaml

    from lafite_core.config import config_from_dict

    data = yaml.safe_load(open("configs/lift_oracle.yaml"))
    data["env"]["num_envs"] = num_envs
    data["env"]["groups"] = groups
    data["train"]["total_steps"] = steps
    data.setdefault("eval", {})["episodes"] = 0
    if teacher == "none":
        data["feedback"]["source"] = "none"
    elif url is not None:
        llm = yaml.safe_load(open("configs/lift_openai.yaml"))["feedback"]["sources"]["llm_openai"]
        data["feedback"]["source"] = "llm_openai"
        data["feedback"].setdefault("sources", {})["llm_openai"] = {**llm, "base_url": url}
        data["feedback"]["asynchronous"] = teacher.endswith("_async")
    return config_from_dict(data)


def _accounted_run(teacher: str, num_envs: int, steps: int, url: str | None, groups: int = 1) -> dict:
    """One timed ``train()``: the learner's and the workers' seconds per vector step, by part."""
    from learner_timing import LEARNER_PARTS, exclusive, timed_run, worker_totals

    from lafite_core.training.train import train

    cfg = _account_cfg(teacher, num_envs, steps, url, groups)
    with tempfile.TemporaryDirectory() as d:
        with timed_run(Path(d) / "workers") as clock:
            t0 = time.perf_counter()
            train(cfg, Path(d) / "run", progress=False, evaluate_after=False)
            wall = time.perf_counter() - t0
        workers = worker_totals(Path(d) / "workers")
        rows = list(csv.DictReader(open(Path(d) / "run" / "metrics.csv")))
    vsteps = int(rows[-1]["env_steps"]) // num_envs  # with env.groups a step is several calls
    own, own_cpu = exclusive(clock.seconds, LEARNER_PARTS), exclusive(clock.cpu, LEARNER_PARTS)
    rollout_parts = [k for k, parent in LEARNER_PARTS.items() if parent is not None or k == "rollout"]
    serial = clock.seconds["rollout"] - clock.seconds["worker_wait"]
    iteration = sum(clock.seconds[k] for k in ("rollout", "returns", "update", "end_iteration"))
    w = workers["seconds"]
    busy = sum(w.get(k, 0.0) for k in ("step", "reset", "send")) / workers["workers"]
    return {
        "teacher": teacher if groups == 1 else f"{teacher}_groups{groups}",
        "groups": groups,
        "num_envs": num_envs,
        "workers": workers["workers"],
        "vector_steps": vsteps,
        "env_steps": int(rows[-1]["env_steps"]),
        "queries": sum(int(r["queries"] or 0) for r in rows),
        "wall_s": wall,
        "learner_ms_per_vector_step": {k: 1e3 * own[k] / vsteps for k in rollout_parts},
        "learner_cpu_ms_per_vector_step": {k: 1e3 * own_cpu[k] / vsteps for k in rollout_parts},
        "learner_serial_ms_per_env_step": 1e3 * serial / (vsteps * num_envs),
        "learner_cpu_ms_per_env_step": 1e3 * clock.cpu["rollout"] / (vsteps * num_envs),
        "worker_wait_ms_per_vector_step": 1e3 * clock.seconds["worker_wait"] / vsteps,
        "collection_s": clock.seconds["rollout"],
        "per_iteration_s": {k: own[k] / len(rows) for k in ("returns", "update", "end_iteration")},
        "steps_per_s": vsteps * num_envs / iteration,
        "worker_ms_per_vector_step": {k: 1e3 * v / vsteps / workers["workers"] for k, v in w.items()},
        "worker_busy_in_collection": busy / clock.seconds["rollout"],
    }


def _bare(num_envs: int, vsteps: int) -> float:
    """Seconds to step the same envs and workers ``vsteps`` times with random actions, nothing else."""
    from lafite_core.envs.tasks import builtin_task
    from lafite_core.envs.vector_env import PandaVectorEnv
    from lafite_core.training.run_setup import env_kwargs

    cfg = _account_cfg("none", num_envs, 1, None)
    venv = PandaVectorEnv(env_kwargs(cfg, builtin_task("lift")), num_envs, cfg.env.workers, stagger=cfg.env.stagger)
    rng = np.random.default_rng(0)
    try:
        venv.reset(seed=0)
        for _ in range(5):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        t0 = time.perf_counter()
        for _ in range(vsteps):
            venv.step(rng.uniform(-1, 1, (num_envs, 4)))
        return time.perf_counter() - t0
    finally:
        venv.close()


def part_accounting(
    steps: int, env_counts: list[int], teachers: list[str], groups: tuple[int, ...] = (1,), abba: bool = False
) -> dict:
    """Per part, where a Lift run's time goes, with every teacher at every env count; bare stepping
    before the first run and after each, so a run is set against the two measurements around it (the
    machine drifts). ``abba``: the runs again in reverse order (A B B A), so drift does not favour
    whichever comes second; :func:`_print_repeats` gives each setting's mean."""
    import subprocess

    import yaml

    out: dict = {"runs": []}
    servers, urls = [], {}
    model = yaml.safe_load(open("configs/lift_openai.yaml"))["feedback"]["sources"]["llm_openai"]["model"]
    latencies = sorted({ACCOUNT_TEACHERS[t] for t in teachers} - {None})
    for i, latency in enumerate(latencies):
        port = 18461 + i
        cmd = [sys.executable, "-m", "lafite_rule_oracle.text_server", "--task", "lift", "--port", str(port)]
        servers.append(subprocess.Popen([*cmd, "--model", model, "--latency", str(latency)]))
        urls.update({t: f"http://127.0.0.1:{port}/v1" for t in teachers if ACCOUNT_TEACHERS[t] == latency})
    try:
        _wait_ready(set(urls.values()))
        for n in env_counts:
            # at 0.5 s an answer, a full-length run would take most of an hour: a quarter of it
            lengths = {t: steps // 4 if ACCOUNT_TEACHERS[t] == 0.5 else steps for t in teachers}
            order = [(t, g) for t in teachers for g in groups]
            order += order[::-1] if abba else []
            bare = [_bare(n, steps // n) / (steps // n)]  # per vector step
            for t, g in order:
                r = _accounted_run(t, n, lengths[t], urls.get(t), g)
                bare.append(_bare(n, steps // n) / (steps // n))
                r["bare_ms_per_vector_step"] = [1e3 * b for b in bare[-2:]]  # just before and just after
                r["bare_s"] = float(np.mean(bare[-2:])) * r["vector_steps"]
                r["collection_vs_bare"] = r["collection_s"] / r["bare_s"]
                r["extrapolation"] = extrapolate(r)
                out["runs"].append(r)
                print(f"accounted {r['teacher']} at {n} envs: {r['steps_per_s']:.0f} env-steps/s", flush=True)
    finally:
        for p in servers:
            p.terminate()
            p.wait(timeout=10)
    _print_accounting(out["runs"])
    out["repeats"] = _print_repeats(out["runs"])
    return out


def _print_repeats(runs: list[dict]) -> list[dict]:
    """Each accounted setting (teacher, envs, groups) over its runs: mean and per-run values."""
    by: dict[tuple, list[dict]] = {}
    for r in runs:
        by.setdefault((r["teacher"], r["num_envs"], r.get("groups", 1)), []).append(r)
    rows = []
    if any(len(rs) > 1 for rs in by.values()):
        print("\nEach setting over its runs (mean; per run in order)")
    for (teacher, n, g), rs in by.items():
        row = {"teacher": teacher, "num_envs": n, "groups": g, "runs": len(rs)}
        for key in ("collection_vs_bare", "steps_per_s", "learner_cpu_ms_per_env_step"):
            row[key] = [r[key] for r in rs]
            row[f"{key}_mean"] = float(np.mean(row[key]))
        rows.append(row)
        if len(rs) > 1:
            ratios = ", ".join(f"{x:.2f}x" for x in row["collection_vs_bare"])
            speeds = ", ".join(f"{x:.0f}" for x in row["steps_per_s"])
            print(
                f"{teacher}/{n} groups {g}: collection / bare {row['collection_vs_bare_mean']:.2f}x ({ratios}); "
                f"env-steps/s {row['steps_per_s_mean']:.0f} ({speeds})"
            )
    return rows


def extrapolate(run: dict, cores: tuple[int, ...] = (4, 8, 16)) -> dict:
    """Env steps/s on more cores, on paper, from one accounted run's per-part costs.

    One core runs the learner, the others a worker each. Per env step, the learner spends ``t_l``
    (its CPU in the rollout) and the PPO update ``t_u`` (its seconds per iteration over the
    iteration's env steps); the workers, ``t_w`` of work (step, resets, replies) shared by ``W``
    of them. Stepping and the learner take turns today: ``1 / (t_l + t_w / W + t_u)``; with the
    two overlapped perfectly, ``1 / (max(t_l, t_w / W) + t_u)``. The learner is the limit from
    ``W = t_w / t_l`` workers on.
    """
    n, workers = run["num_envs"], run["workers"]
    w = run["worker_ms_per_vector_step"]
    t_w = sum(w.get(k, 0.0) for k in ("step", "reset", "send")) * workers / n / 1e3
    t_l = run["learner_cpu_ms_per_env_step"] / 1e3
    t_u = sum(run["per_iteration_s"].values()) / (n * 32)  # configs/lift_oracle.yaml: 32 steps per env
    out = {"worker_ms_per_env_step": 1e3 * t_w, "learner_ms_per_env_step": 1e3 * t_l}
    out["update_ms_per_env_step"] = 1e3 * t_u
    for c in cores:
        w_c = c - 1
        out[f"{c}_cores"] = {"serial": 1 / (t_l + t_w / w_c + t_u), "overlapped": 1 / (max(t_l, t_w / w_c) + t_u)}
    out["learner_limit_cores"] = 1 + t_w / t_l
    return out


def _wait_ready(urls: Any) -> None:
    import httpx

    for url in urls:
        for _ in range(100):
            try:
                if httpx.get(f"{url}/models", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        else:
            raise SystemExit(f"the stand-in server at {url} did not start")


def _print_accounting(runs: list[dict]) -> None:
    from learner_timing import LEARNER_PARTS

    for r in runs:
        r.setdefault("extrapolation", extrapolate(r))

    cols = [f"{r['teacher']}/{r['num_envs']}" for r in runs]
    for kind, key in (("CPU", "learner_cpu_ms_per_vector_step"), ("wall", "learner_ms_per_vector_step")):
        print(f"\nLearner, {kind} ms per vector step, by part (own time; Lift, configs/lift_oracle.yaml)")
        print(f"{'part':<26}" + "".join(f"{c:>16}" for c in cols))
        for part, parent in LEARNER_PARTS.items():
            if parent is None and part != "rollout":
                continue
            depth = 0
            while parent not in (None, "rollout"):
                depth, parent = depth + 1, LEARNER_PARTS[parent]
            label = "  " * depth + ("rollout, other" if part == "rollout" else part)
            print(f"{label:<26}" + "".join(f"{r[key].get(part, 0.0):>16.2f}" for r in runs))
    print()
    lines = [
        ("learner CPU, ms/env step", lambda r: r["learner_cpu_ms_per_env_step"], "{:.3f}"),
        ("learner serial, ms/env step", lambda r: r["learner_serial_ms_per_env_step"], "{:.3f}"),
        ("collection / bare stepping", lambda r: r["collection_vs_bare"], "{:.2f}x"),
        ("PPO update, s/iteration", lambda r: r["per_iteration_s"]["update"], "{:.2f}"),
        ("end of iteration, s", lambda r: r["per_iteration_s"]["end_iteration"], "{:.3f}"),
        ("training env-steps/s", lambda r: r["steps_per_s"], "{:.0f}"),
        ("answers per 1000 env steps", lambda r: 1e3 * r.get("queries", 0) / r["env_steps"], "{:.0f}"),
        ("workers busy, collecting", lambda r: r["worker_busy_in_collection"], "{:.0%}"),
    ]
    for label, get, fmt in lines:
        print(f"{label:<26}" + "".join(f"{fmt.format(get(r)):>16}" for r in runs))
    print("\nOne worker, ms per vector step, by part")
    from learner_timing import WORKER_PARTS

    for part in WORKER_PARTS:
        print(f"{part:<26}" + "".join(f"{r['worker_ms_per_vector_step'].get(part, 0.0):>16.2f}" for r in runs))
    print("\nOn paper: env-steps/s on more cores (one learner core, a worker on each other), serial | overlapped")
    for c in (4, 8, 16):
        cells = [r["extrapolation"][f"{c}_cores"] for r in runs]
        text = [f"{x['serial']:.0f} | {x['overlapped']:.0f}" for x in cells]
        print(f"{c} cores".ljust(26) + "".join(f"{t:>16}" for t in text))
    limits = [f"{r['extrapolation']['learner_limit_cores']:.1f} cores" for r in runs]
    print("learner-bound from".ljust(26) + "".join(f"{t:>16}" for t in limits))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parts = ["step", "vector", "train", "render", "accounting", "learners", "gradient"]
    ap.add_argument("--parts", nargs="+", default=["step", "vector", "train"], choices=parts)
    ap.add_argument("--step-steps", type=int, default=300, help="control steps per task and physics")
    ap.add_argument("--vector-steps", type=int, default=4800, help="env steps per vectorised measurement (fast)")
    ap.add_argument("--train-steps", type=int, default=8192, help="env steps per training measurement (fast)")
    ap.add_argument("--account-steps", type=int, default=32768, help="env steps per accounted run")
    ap.add_argument("--learner-steps", type=int, default=24576, help="env steps per learner run (SAC warms up 5k)")
    ap.add_argument("--gradient-reps", type=int, default=200, help="gradient steps timed per learner")
    ap.add_argument("--account-envs", type=int, nargs="+", default=[16, 32], help="env counts accounted")
    ap.add_argument("--account-teachers", nargs="+", default=list(ACCOUNT_TEACHERS), choices=list(ACCOUNT_TEACHERS))
    ap.add_argument("--account-groups", type=int, nargs="+", default=[1], help="env.groups values accounted")
    ap.add_argument("--account-abba", action="store_true", help="the accounted runs again in reverse order (A B B A)")
    ap.add_argument(
        "--accounting-report", nargs="+", metavar="JSON", help="print the accounting tables of saved runs, side by side"
    )
    ap.add_argument(
        "--switch-interval",
        type=float,
        metavar="S",
        help="sys.setswitchinterval(S) before the runs (Python's default: 0.005 s); recorded in the settings",
    )
    ap.add_argument("--full-run", action="store_true", help="also time a 200k-step Lift oracle run (fast physics)")
    ap.add_argument("--out", default="benchmarks/out/throughput.json")
    a = ap.parse_args()
    if a.accounting_report:
        runs = []
        for f in a.accounting_report:
            for r in json.loads(Path(f).read_text())["accounting"]["runs"]:
                runs.append({**r, "teacher": f"{Path(f).stem.rsplit('_', 1)[-1]}:{r['teacher']}"})
        _print_accounting(runs)
        return
    if a.switch_interval is not None:
        sys.setswitchinterval(a.switch_interval)
    res: dict = {"settings": vars(a), "cpus": os.cpu_count(), "python": sys.version.split()[0]}
    res["switch_interval_s"] = sys.getswitchinterval()
    res["load_average_before"] = os.getloadavg()  # 1, 5, 15 min: what else ran on the machine
    if "step" in a.parts:
        res["step"] = part_step(a.step_steps)
    if "vector" in a.parts:
        res["vector"] = part_vector(16, a.vector_steps)
    if "train" in a.parts:
        res["train"] = part_train(a.train_steps)
    if "render" in a.parts:
        res["render"] = part_render(a.train_steps)
    if "accounting" in a.parts:
        res["accounting"] = part_accounting(
            a.account_steps, a.account_envs, a.account_teachers, a.account_groups, a.account_abba
        )
    if "learners" in a.parts:
        res["learners"] = part_learners(a.learner_steps)
    if "gradient" in a.parts:
        res["gradient"] = part_gradient(a.gradient_reps)
    if a.full_run:
        r = _train("fast", "rule_oracle", 200_000, config="configs/lift_oracle.yaml")
        res["full_run"] = r
        print(
            f"\n200k-step Lift oracle run (configs/lift_oracle.yaml, fast): {r['wall_s'] / 60:.1f} min wall "
            f"(collection {r['collect_share']:.0%}, PPO update {r['learn_share']:.0%}), "
            f"eval success {r['eval_success']}"
        )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(f"\nwrote {a.out}")


if __name__ == "__main__":
    main()
