import json
import subprocess
import sys

import pytest

from lafite_core.experiments.judge_bench import (
    MARGINS,
    coverage_accuracy,
    expected_success,
    tolerance_curve,
    wilson,
)
from lafite_core.feedback.loop import read_jsonl
from lafite_core.values import Verdict


def bench(*args):
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "judge-bench", *args], capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_oracle_agrees_with_itself_noisy_oracle_by_its_error_rate(tmp_path):
    out = tmp_path / "jb"
    bench(
        "--task",
        "lift",
        "--episodes",
        "6",
        "--decisive",
        "0",
        "--source",
        "rule_oracle",
        "--source",
        "noisy=rule_oracle {mistake: 0.3, seed: 1}",
        "--source",
        "dead=llm_openai {base_url: 'http://127.0.0.1:9/v1', retries: 0, tools: none}",
        "--out",
        str(out),
    )
    res = json.loads((out / "judge_bench.json").read_text())
    rows = read_jsonl(out / "transitions.jsonl")
    assert res["transitions"] == len(rows) >= 60
    assert set(res["phases"]) == {"approach", "grasp", "lift"}  # every phase of the task is covered
    assert {r["behaviour"] for r in rows} == {"scripted", "perturbed", "random", "reversed"}
    oracle, noisy, dead = res["sources"]["rule_oracle"], res["sources"]["noisy"], res["sources"]["dead"]
    assert oracle["accuracy"] == oracle["coverage"] == oracle["balanced_accuracy"] == 1.0
    assert oracle["signed_on_neutral"] == 0.0
    assert all((p["accuracy"], p["coverage"]) == (1.0, 1.0) for p in oracle["per_phase"].values())
    assert abs(noisy["accuracy"] - 0.7) < 0.12 and noisy["coverage"] == 1.0, noisy["accuracy"]
    # a teacher whose every query failed agrees with nothing (its neutrals are not agreement)
    assert dead["errors"] == len(rows) and dead["coverage"] == 0.0 and dead["accuracy"] is None
    assert dead["abstain_rate"] == 1.0 and "| dead | - | - | 0% |" in (out / "judge_bench.md").read_text()
    c = noisy["confusion"]
    assert sum(sum(row.values()) for row in c.values()) == len(rows)
    assert c["good"]["bad"] + c["bad"]["good"] > 0 and c["neutral"]["good"] == c["neutral"]["bad"] == 0
    for f in ("judge_bench.md", "judge_bench.png"):
        assert (out / f).stat().st_size > 0
    # the saved set scores another source on exactly the same questions; --model: a feedback model's
    # learning curve on the oracle's answers about other transitions
    out2 = tmp_path / "jb2"
    bench(
        "--task", "lift", "--transitions", str(out / "transitions.jsonl"), "--source", "rule_oracle",
        "--out", str(out2), "--model", "ensemble {members: 3}", "--model-answers", "20", "400",
    )  # fmt: skip
    res2 = json.loads((out2 / "judge_bench.json").read_text())
    assert res2["transitions"] == len(rows) and res2["sources"]["rule_oracle"]["confusion"] == oracle["confusion"]
    few, many = res2["sources"]["rule_oracle"]["model_curve"]
    assert (few["answers"], many["answers"]) == (20, 400)
    assert sum(p["answers"] for p in many["per_phase"].values()) == 400
    assert many["accuracy"] >= 0.75 and many["accuracy"] > few["accuracy"], (few, many)
    assert "| rule_oracle | 400 |" in (out2 / "judge_bench.md").read_text()
    # the fixed, seeded set is the same, byte for byte, when another process collects it
    out3 = tmp_path / "jb3"
    bench("--task", "lift", "--episodes", "6", "--decisive", "0", "--source", "rule_oracle", "--out", str(out3))
    assert (out3 / "transitions.jsonl").read_bytes() == (out / "transitions.jsonl").read_bytes()


def _row(oracle, phase="approach"):
    return {"oracle": oracle, "phase": phase}


def test_coverage_accuracy_curve_and_expected_success(tmp_path):
    # margins 0.9 (right), 0.5 (right), 0.2 (wrong), 0.1 (right): raising min_margin drops the wrong one
    pairs = [
        (_row(1), Verdict(1, info={"margin": 0.9})),
        (_row(-1), Verdict(-1, info={"margin": -0.5})),
        (_row(1, "grasp"), Verdict(-1, info={"margin": -0.2})),
        (_row(-1, "grasp"), Verdict(-1, info={"margin": -0.1})),
    ]
    curve = {p["min_margin"]: p for p in coverage_accuracy(pairs, ["approach", "grasp"])}
    assert (curve[0.0]["coverage"], curve[0.0]["accuracy"]) == (1.0, 0.75)
    assert curve[0.0]["balanced_accuracy"] == (1 / 2 + 2 / 2) / 2  # good moves: 1 of 2 right; bad: 2 of 2
    assert (curve[0.15]["coverage"], curve[0.15]["accuracy"]) == (0.75, 2 / 3)
    assert (curve[0.25]["coverage"], curve[0.25]["accuracy"]) == (0.5, 1.0)
    assert curve[0.25]["per_phase"]["grasp"] == {
        "coverage": 0.0, "accuracy": None, "balanced_accuracy": None, "answered": 0, "accuracy_ci95": None,
    }  # fmt: skip
    assert curve[0.25]["answered"] == 2 and curve[0.25]["accuracy_ci95"] == wilson(2, 2)
    assert curve[0.95]["coverage"] == 0.0 and curve[0.95]["accuracy"] is None
    # a source without confidences is one point
    plain = [(_row(1), Verdict(1)), (_row(-1), Verdict(0)), (_row(-1), Verdict(0, error="timeout"))]
    (point,) = coverage_accuracy(plain, ["approach"])
    assert point["min_margin"] is None and point["coverage"] == 1 / 3 and point["accuracy"] == 1.0
    teachers = {
        "arms": {
            "k4": {"eval_success_mean": 0.9},
            "eps0.2": {"eval_success_mean": 0.5},
            "none": {"eval_success_mean": 0.01},
        }
    }
    (tmp_path / "teachers.json").write_text(json.dumps(teachers))
    tol = tolerance_curve(tmp_path / "teachers.json")
    assert tol == [(0.0, 0.9), (0.2, 0.5)]
    assert expected_success(0.9, tol) == pytest.approx(0.7) and expected_success(0.5, tol) == 0.5


def test_real_llm_is_scored_and_recorded(llama_server, tmp_path):
    out = tmp_path / "jb"
    # one llama.cpp thread answers one request at a time: the queue wait must not count as a timeout
    src = (
        f"smollm2=llm_openai {{base_url: '{llama_server}', model: judge, tools: none, constrain: grammar,"
        " concurrency: 4, timeout_s: 120}"
    )
    bench(
        "--task",
        "lift",
        "--episodes",
        "3",
        "--limit",
        "24",
        "--source",
        src,
        "--source",
        src.replace("smollm2=", "smollm2_logprobs=").replace("}", ", verdict: logprobs}"),
        "--source",
        "rule_oracle",
        "--out",
        str(out),
    )
    res = json.loads((out / "judge_bench.json").read_text())
    r = res["sources"]["smollm2"]
    # a 135M model judges near chance: the number is recorded, not asserted
    assert r["queries"] == 24 and r["errors"] == 0 and 0.0 <= r["accuracy"] <= 1.0
    assert r["abstain_rate"] == 0.0 and r["coverage"] == 1.0  # the grammar forces good/bad
    assert r["latency_p50_s"] > 0 and r["tokens_per_query"] > 100
    lp = res["sources"]["smollm2_logprobs"]
    assert lp["errors"] == 0 and [p["min_margin"] for p in lp["curve"]] == list(MARGINS)
    cov = [p["coverage"] for p in lp["curve"]]
    assert cov == sorted(cov, reverse=True) and cov[0] > 0  # a higher min_margin answers less
    md = (out / "judge_bench.md").read_text()
    assert "| smollm2 |" in md and "| smollm2_logprobs (min_margin 0.3) |" in md


def test_default_set_is_balanced_and_separates_ten_from_twenty_percent_mistakes(tmp_path):
    from collections import Counter

    out = tmp_path / "jb"
    bench(
        "--task", "lift", "--source", "rule_oracle", "--source", "eps0.1=rule_oracle {mistake: 0.1}",
        "--source", "eps0.2=rule_oracle {mistake: 0.2}", "--out", str(out),
    )  # fmt: skip
    res = json.loads((out / "judge_bench.json").read_text())
    decisive = [r for r in read_jsonl(out / "transitions.jsonl") if r["oracle"] != 0]
    cells = Counter((r["phase"], r["oracle"]) for r in decisive)
    # every phase, good and bad moves where the episodes have them (Lift's short lift phase: good only)
    assert len(decisive) == 240 and {p for p, _ in cells} == {"approach", "grasp", "lift"} and len(cells) == 5, cells
    # collected, two thirds of the decisive moves are good approaches; balanced, no cell holds half
    assert max(cells.values()) < 120 and sum(n for (_, v), n in cells.items() if v == -1) >= 30, cells
    ten, twenty = res["sources"]["eps0.1"], res["sources"]["eps0.2"]
    assert twenty["accuracy_ci95"][1] < ten["accuracy_ci95"][0], (ten, twenty)
    assert res["sources"]["rule_oracle"]["answered"] == 240
    assert "(n=240)" in (out / "judge_bench.md").read_text()


def test_advice_is_scored_per_axis_against_the_oracles(tmp_path):
    from lafite_core.experiments.judge_bench import run_judge_bench

    specs = ["rule_oracle", "half=rule_oracle {advice_mistake: 0.5, seed: 2}", "text_rules"]
    res = run_judge_bench("lift", specs, tmp_path, episodes=3, decisive=0, advice=True)
    exact, half, text = (res["sources"][k]["advice"] for k in ("rule_oracle", "half", "text_rules"))
    assert exact["given"] > 0.9  # the oracle advises wherever the state names a target
    assert all(a["agreement"] == 1.0 and a["n"] > 0 for a in exact["per_axis"].values())
    assert 0.3 < half["per_axis"]["dz"]["agreement"] < 0.7  # half its signs flipped
    assert text["given"] == 0.0  # the text-only judge does not advise
    assert "| half |" in (tmp_path / "judge_bench.md").read_text().split("Advice (`--advice`)")[1]


def test_percent_never_rounds_a_partial_fraction_to_all_or_none():
    from lafite_core.experiments.judge_bench_report import percent

    assert percent(239 / 240) == "99.6%"  # coverage 239 of 240 is not 100%
    assert percent(1 / 240) == "0.4%"
    assert percent(1.0) == "100%" and percent(0.0) == "0%" and percent(0.5) == "50%"
    assert percent(1 - 1e-5) == ">99.9%" and percent(1e-5) == "<0.1%"
    assert percent(None) == "-"


def test_bad_sources_and_files_are_refused_before_any_episode_is_collected(tmp_path):
    from conftest import lafite

    cases = [
        (["--source", "rule_oracel"], "--source 'rule_oracel': unknown source 'rule_oracel'; valid sources are"),
        (["--source", "rule_oracle {mistak: 0.2}"], "unknown option 'mistak'; valid options are"),
        (["--source", "a=rule_oracle", "--source", "a=rule_oracle {mistake: 0.1}"], "the label 'a' is taken"),
        (["--source", "rule_oracle", "--tolerance", str(tmp_path / "none.json")], "none.json: no such file"),
    ]
    for args, message in cases:
        proc = lafite("judge-bench", "--task", "lift", *args, "--out", str(tmp_path / "jb"), expect=2)
        assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "jb" / "transitions.jsonl").exists()  # nothing was collected


def test_the_models_learning_curve_reads_the_tasks_own_features(monkeypatch):
    """A plugin task with its own TaskSpec.features: judge-bench's model learns what the task's runs learn."""
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.experiments import judge_bench_model
    from lafite_core.feedback.model import transition_features

    saved = Path(__file__).parents[2] / "benchmarks" / "results" / "judge_bench_transitions.jsonl"
    rows = read_jsonl(saved)  # real Lift transitions, as judge-bench saves them
    monkeypatch.setattr(judge_bench_model, "pool_rows", lambda task, answers, seed: rows[30:])
    task = replace(BUILTIN_TASKS["lift"], features=lambda t, tr: transition_features(t, tr)[:7])
    widths = []

    class Widths:  # a model that records what it is given and knows nothing
        def fit(self, x, y):
            widths.append(x.shape[1])

        def predict(self, x):
            widths.append(x.shape[1])
            return np.full((1, len(x), 3), 1 / 3)

    class Alternating:  # any answers: what is checked is what the model reads
        def judge(self, queries):
            return [Verdict((-1, 1)[i % 2]) for i in range(len(queries))]

    curve = judge_bench_model.model_curve(task, Alternating(), rows[:30], Widths, answers=(20,))
    assert widths == [7, 7] and curve[0]["answers"] == 20
