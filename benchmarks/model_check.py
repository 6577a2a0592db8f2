"""Where does a run's feedback model go wrong? Its final verdicts and advice, per task phase, against the oracle.

    python benchmarks/model_check.py RUN_DIR [RUN_DIR ...] [--episodes 60] [--seed 7] [--json FILE]

Each ``RUN_DIR`` is a ``lafite train`` output with a feedback model (``feedback.model``): its
``config.yaml`` and ``resume.pt``, which holds the model (and, with ``feedback.advice`` on, the
advice it learned) as the run left it. The model is scored on motions it never saw: the k-step
windows (k of the run's ``every_k``) of scripted, perturbed, reversed and random episodes
(judge-bench's behaviours, :func:`lafite_core.experiments.judge_bench_set.collect`, env seeds from
``--seed``), labelled by the rule oracle (verdict) and by :func:`lafite_core.feedback.advice.advise`
(advice from the motion's end state). Per phase: the share of the oracle's decisive verdicts the
model gives (it says neutral where it is unsure: ``answered``), the share of its own decisive
verdicts that are wrong, and per advised axis the share the model signs as the oracle does (0 or
no advice counts as a miss). Prints a markdown table; ``--json FILE`` writes the numbers and the
table beside them (``FILE`` with ``.md``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path


def load_asker(run: Path):
    """The run's config, task and :class:`~lafite_core.feedback.asking.ModelAsker` as ``resume.pt`` left it."""
    import torch

    from lafite_core.config import load_config
    from lafite_core.training.run_setup import make_model, resolve

    cfg = load_config(run / "config.yaml")
    setup = resolve(cfg)
    asker = make_model(setup)
    if asker is None:
        raise SystemExit(f"{run}: the run has no feedback model (feedback.model is empty)")
    asker.load_state_dict(torch.load(run / "resume.pt", weights_only=False)["infos"]["lafite"]["model"])
    return cfg, setup.task, asker


def check(run: Path, episodes: int, seed: int) -> dict:
    from lafite_core.experiments.judge_bench_set import collect, row_query
    from lafite_core.feedback.advice import advise
    from lafite_core.feedback.rules import decide, measure

    cfg, task, asker = load_asker(run)
    k = int(cfg.feedback.schedule.get("k", 4))
    rows = collect(task, episodes, seed, k=k)
    trs = [row_query(i, r).transition for i, r in enumerate(rows)]
    x = asker.features(trs)
    verdicts, _ = asker.predict(x)
    advice = asker.advice.predict(x) if asker.advice is not None else [None] * len(trs)
    per: dict[str, dict] = defaultdict(lambda: {"n": 0, "decisive": 0, "answered": 0, "wrong": 0, "axes": [0, 0]})
    for tr, v, a in zip(trs, (int(v) for v in verdicts), advice, strict=True):
        p = per[task.phase(tr.before)]
        want = decide(task, measure(task, tr))[0]
        p["n"] += 1
        p["decisive"] += want != 0
        p["answered"] += want != 0 and v != 0
        p["wrong"] += v != 0 and v != want
        truth = advise(task, tr.after)
        if truth is not None and asker.advice is not None:
            got = a or (0, 0, 0, 0)
            for t, g in zip(truth, got, strict=True):
                if t:
                    p["axes"][0] += g == t
                    p["axes"][1] += 1
    return {"run": str(run), "answers": dict(asker.phases), "phases": dict(per)}


def table(results: list[dict]) -> str:
    lines = [
        "| run | phase | motions | teacher answers in it | oracle decisive: the model signs | "
        "the model's decisive verdicts wrong | advised axes signed as the oracle |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for phase, p in r["phases"].items():
            own = p["answered"] + p["wrong"]
            axes = f"{p['axes'][0] / p['axes'][1]:.0%}" if p["axes"][1] else "-"
            lines.append(
                f"| {Path(r['run']).parent.name}/{Path(r['run']).name} | {phase} | {p['n']} | "
                f"{r['answers'].get(phase, 0)} | {p['answered'] / max(p['decisive'], 1):.0%} of {p['decisive']} | "
                f"{p['wrong'] / own if own else 0:.0%} | {axes} |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    results = [check(run, a.episodes, a.seed) for run in a.runs]
    print(table(results))
    if a.json:
        a.json.write_text(json.dumps({"episodes": a.episodes, "seed": a.seed, "runs": results}, indent=1))
        a.json.with_suffix(".md").write_text(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
