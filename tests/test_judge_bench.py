import json
import subprocess
import sys

from lafite_core.feedback import read_jsonl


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
        "--source",
        "rule_oracle",
        "--source",
        "noisy=rule_oracle {mistake: 0.3, seed: 1}",
        "--out",
        str(out),
    )
    res = json.loads((out / "judge_bench.json").read_text())
    rows = read_jsonl(out / "transitions.jsonl")
    assert res["transitions"] == len(rows) >= 60
    assert set(res["phases"]) == {"approach", "grasp", "lift"}  # every phase of the task is covered
    assert {r["behaviour"] for r in rows} == {"scripted", "perturbed", "random"}
    oracle, noisy = res["sources"]["rule_oracle"], res["sources"]["noisy"]
    assert oracle["agreement"] == 1.0 and all(v == 1.0 for v in oracle["per_phase_agreement"].values())
    decided = 1 - oracle["abstain_rate"]
    expected = 1 - 0.3 * decided  # only good/bad verdicts can be flipped
    assert abs(noisy["agreement"] - expected) < 0.12, (noisy["agreement"], expected)
    c = noisy["confusion"]
    assert sum(sum(row.values()) for row in c.values()) == len(rows)
    assert c["good"]["bad"] + c["bad"]["good"] > 0 and c["neutral"]["good"] == c["neutral"]["bad"] == 0
    for f in ("judge_bench.md", "judge_bench.png"):
        assert (out / f).stat().st_size > 0
    # the saved set scores another source on exactly the same questions
    out2 = tmp_path / "jb2"
    bench(
        "--task", "lift", "--transitions", str(out / "transitions.jsonl"), "--source", "rule_oracle", "--out", str(out2)
    )
    res2 = json.loads((out2 / "judge_bench.json").read_text())
    assert res2["transitions"] == len(rows) and res2["sources"]["rule_oracle"]["confusion"] == oracle["confusion"]


def test_real_llm_is_scored_and_recorded(llama_server, tmp_path):
    out = tmp_path / "jb"
    src = f"smollm2=llm_openai {{base_url: '{llama_server}', model: judge, tools: none, constrain: grammar}}"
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
        "rule_oracle",
        "--out",
        str(out),
    )
    res = json.loads((out / "judge_bench.json").read_text())
    r = res["sources"]["smollm2"]
    # a 135M model judges near chance: the number is recorded, not asserted
    assert r["queries"] == 24 and r["errors"] == 0 and 0.0 <= r["agreement"] <= 1.0
    assert r["abstain_rate"] == 0.0  # the grammar forces good/bad
    assert r["latency_p50_s"] > 0 and r["tokens_per_query"] > 100
    assert "| smollm2 |" in (out / "judge_bench.md").read_text()
