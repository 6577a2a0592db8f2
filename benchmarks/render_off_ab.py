"""Rendering off costs nothing: PPO training throughput of this tree vs a revision before rendering existed.

    python benchmarks/render_off_ab.py [--rev e2d4d7d] [--rounds 3] [--steps 8192]

Checks out ``--rev`` (default: the last commit before ``env.render`` and the frames plumbing) in a
temporary git worktree and trains the same Lift oracle run (fast physics, 16 envs, no
evaluation) with each tree in turn, ``--rounds`` times, in the order A B, B A, A B ... so that a
machine load that drifts linearly hits both alike. Prints env-steps/s per run (the first PPO
iteration, worker start-up, left out) and the ratio of the means, and writes
``benchmarks/out/render_off_ab.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = {"lafite_rule_oracle": "rule_oracle", "lafite_openai": "llm_openai", "lafite_vllm": "llm_vllm"}
PLUGINS |= {"lafite_keyboard_human": "keyboard_human"}


def _train(tree: Path, extra_path: Path | None, out: Path, steps: int) -> float:
    env = {**os.environ, "GIT_PYTHON_REFRESH": "quiet"}
    if extra_path is not None:  # the old tree's modules (and its plugins, by their package names) first
        env["PYTHONPATH"] = f"{tree}{os.pathsep}{extra_path}"
    args = ["train", "configs/lift_oracle.yaml", "--set", f"train.total_steps={steps}", "--set", "eval.episodes=1"]
    subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", *args, "--out", str(out), "--no-progress"],
        cwd=tree,
        env=env,
        check=True,
        capture_output=True,
    )
    rows = list(csv.DictReader(open(out / "metrics.csv")))[1:]
    return sum(float(r["steps_per_s"]) for r in rows) / len(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="e2d4d7d", help="the revision to compare with (before rendering)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=8192)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "render_off_ab.json"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old, links = Path(tmp) / "old", Path(tmp) / "links"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(old), a.rev], cwd=ROOT, check=True, capture_output=True
        )
        try:
            links.mkdir()
            for pkg, folder in PLUGINS.items():
                (links / pkg).symlink_to(old / "plugins" / folder)
            rates: dict[str, list[float]] = {"this tree": [], a.rev: []}
            for k in range(a.rounds):
                order = [("this tree", ROOT, None), (a.rev, old, links)]
                for name, tree, extra in order if k % 2 == 0 else order[::-1]:  # ABBA: a linear drift cancels
                    run = Path(tmp) / f"{'new' if extra is None else 'old'}{k}"
                    rates[name].append(_train(tree, extra, run, a.steps))
                print(
                    f"round {k + 1}: this tree {rates['this tree'][-1]:.0f}, {a.rev} {rates[a.rev][-1]:.0f} env-steps/s"
                )
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, capture_output=True)
    mean = {k: sum(v) / len(v) for k, v in rates.items()}
    ratio = mean["this tree"] / mean[a.rev]
    print("\n| tree | env-steps/s per run | mean |\n|---|---|---|")
    for k, v in rates.items():
        print(f"| {k} | {', '.join(f'{x:.0f}' for x in v)} | {mean[k]:.0f} |")
    print(f"\nthis tree / {a.rev} = {ratio:.3f} (rendering off, 16 envs, Lift oracle, fast physics)")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"settings": vars(a), "steps_per_s": rates, "ratio": ratio}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
