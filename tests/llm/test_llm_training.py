"""Training with LLM teachers over real HTTP: a loopback server that fails, and a real small LLM."""

import csv
import threading
import time
from pathlib import Path

import pytest
from openai_server import FakeOpenAI

from lafite_core.config import config_from_dict
from lafite_core.feedback.loop import read_jsonl
from lafite_core.training.train import train

SECRET = "sk-lafite-test-0123456789SECRET"


def tiny(source, options, steps=128):
    return config_from_dict(
        {
            "env": {"num_envs": 4, "workers": 2, "horizon": 20},
            "feedback": {"source": source, "options": options},
            "train": {"total_steps": steps, "rsl_rl": {"num_steps_per_env": 16, "save_interval": 100}},
            "eval": {"episodes": 1},
        }
    )


def test_server_killed_mid_run_training_completes_and_key_never_written(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    server = FakeOpenAI()
    port = server.port
    state = {"server": server}

    out = tmp_path / "run"

    def logged_errors():
        try:
            return sum('"error": null' not in line for line in (out / "feedback.jsonl").read_text().splitlines())
        except FileNotFoundError:
            return 0

    def kill_and_restart():
        while len(server.requests) < 12:
            time.sleep(0.02)
        server.close()
        # restart once the outage has visibly cost queries (driven by the run, not by the clock)
        while logged_errors() < 3:
            time.sleep(0.02)
        state["server"] = FakeOpenAI(default=("reply", "bad move"), port=port)

    killer = threading.Thread(target=kill_and_restart, daemon=True)
    killer.start()
    options = {
        "base_url": server.base_url,
        "tools": "none",
        "timeout_s": 1.0,
        "retries": 1,
        "backoff_s": 0.05,
        "breaker_failures": 4,
        "breaker_cooldown_s": 0.3,
        "cache": False,
    }
    train(tiny("llm_openai", options, steps=256), out, progress=False)
    killer.join(timeout=10)
    state["server"].close()

    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 4 and rows[-1]["env_steps"] == "256"
    log = read_jsonl(out / "feedback.jsonl")
    assert len(log) == sum(int(r["queries"]) for r in rows) == 64
    errors = [r for r in log if r["error"]]
    assert errors, "the outage produced no errors"
    assert sum(int(r["llm_errors"]) for r in rows) == len(errors)
    assert all(r["score"] == 0 for r in errors)
    assert any(r["score"] == 1 for r in log) and any(r["score"] == -1 for r in log)  # before and after the outage
    assert log[-1]["score"] == -1 and not log[-1]["error"], "queries did not succeed again after the restart"
    assert sum(int(r["prompt_tokens"]) for r in rows) > 0
    # the key went to the server, and nowhere else
    assert server.headers[0]["Authorization"] == f"Bearer {SECRET}"
    for path in Path(out).rglob("*"):
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), f"API key leaked into {path}"
    captured = capfd.readouterr()
    assert SECRET not in captured.out and SECRET not in captured.err


def test_short_training_with_a_real_llm(llama_server, tmp_path):
    options = {
        "base_url": llama_server,
        "model": "judge",
        "tools": "none",
        "constrain": "grammar",
        "timeout_s": 60.0,
        "concurrency": 4,
    }
    out = tmp_path / "llm"
    train(tiny("llm_openai", options, steps=64), out, progress=False)
    log = read_jsonl(out / "feedback.jsonl")
    assert len(log) == 16  # 4 envs, 16 steps, every 4 steps
    assert all(r["source"] == "llm_openai" and r["latency_s"] > 0 for r in log)
    assert all(r["error"] is None for r in log), [r["error"] for r in log if r["error"]]
    # the grammar forces one of the two answers: every reply is exactly one and parses to +-1
    assert all(r["response"] in ("good move", "bad move") and r["score"] in (1, -1) for r in log)
    assert all(r["info"]["prompt_tokens"] > 100 for r in log)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert int(rows[0]["queries"]) == 16 and int(rows[0]["prompt_tokens"]) > 0


def test_logprob_verdicts_with_a_real_llm(llama_server, tmp_path):
    """verdict: logprobs end to end: llama.cpp returns token log-probabilities, every verdict follows its margin."""
    options = {
        "base_url": llama_server,
        "tools": "none",
        "constrain": "grammar",
        "verdict": "logprobs",
        "min_margin": 0.3,
        "timeout_s": 60.0,
        "concurrency": 4,
    }
    out = tmp_path / "llm"
    train(tiny("llm_openai", options, steps=64), out, progress=False)
    log = read_jsonl(out / "feedback.jsonl")
    assert len(log) == 16 and not any(r["error"] for r in log)
    for r in log:
        info = r["info"]
        assert info["p_good"] + info["p_bad"] == pytest.approx(1.0, abs=1e-3)
        assert 0 < info["answer_mass"] <= 1 and info["logprob_position"] == 0
        expected = 1 if info["margin"] > 0.3 else -1 if info["margin"] < -0.3 else 0
        assert r["score"] == expected, r


def test_queries_spread_over_two_servers_and_one_dies(tmp_path):
    """base_url as a list: both servers share the queries; after one dies the other answers them all."""
    good, bad = FakeOpenAI(default=("reply", "good move")), FakeOpenAI(default=("reply", "bad move"))
    urls = {good.base_url: 1, bad.base_url: -1}

    def kill_good():
        while len(good.requests) < 12:
            time.sleep(0.02)
        good.close()

    killer = threading.Thread(target=kill_good, daemon=True)
    killer.start()
    options = {
        "base_url": list(urls),
        "tools": "none",
        "timeout_s": 2.0,
        "retries": 1,
        "backoff_s": 0.05,
        "breaker_failures": 2,
        "breaker_cooldown_s": 60.0,
        "cache": False,
        "concurrency": 4,
    }
    out = tmp_path / "run"
    train(tiny("llm_openai", options, steps=256), out, progress=False)
    killer.join(timeout=10)
    bad.close()
    log = read_jsonl(out / "feedback.jsonl")
    assert len(log) == 64
    served = [r["info"]["server"] for r in log if not r["error"]]
    # every answer came from the server it names (one says good, the other bad)
    assert all(r["score"] == urls[r["info"]["server"]] for r in log if not r["error"])
    assert served.count(good.base_url) >= 6 and served.count(bad.base_url) >= 6  # both took a share
    assert all(s == bad.base_url for s in served[-16:])  # the survivor took over
    assert sum(1 for r in log if r["error"]) <= 4  # a failed attempt is retried on the other server
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    counts: dict[str, list[int]] = {}
    for row in rows:
        for part in row["server_counts"].split():
            url, _, okbad = part.rpartition("=")
            ok, failed = (int(x) for x in okbad.split("/"))
            counts.setdefault(url, [0, 0])
            counts[url][0] += ok
            counts[url][1] += failed
    assert sum(ok + failed for ok, failed in counts.values()) == 64 == sum(int(r["queries"]) for r in rows)
    assert counts[good.base_url][0] == served.count(good.base_url)
    assert counts[bad.base_url][0] == served.count(bad.base_url)


def test_asynchronous_llm_teacher_over_http_trains_and_records_every_answer(tmp_path):
    """feedback.asynchronous with a server that takes 50 ms an answer: the run steps on while it
    thinks, and every answer is logged and counted (the crediting itself: tests/feedback)."""
    from lafite_rule_oracle.text_server import TextJudgeServer

    with TextJudgeServer("lift", latency_s=0.05) as url:
        cfg = config_from_dict(
            {
                "env": {"num_envs": 4, "workers": 2, "horizon": 20},
                "feedback": {"source": "llm_openai", "options": {"base_url": url, "model": "judge", "tools": "none"},
                             "asynchronous": True},
                "train": {"total_steps": 128, "rsl_rl": {"num_steps_per_env": 16, "save_interval": 100}},
                "eval": {"episodes": 1},
            }
        )  # fmt: skip
        train(cfg, tmp_path / "run", progress=False)
    log = read_jsonl(tmp_path / "run" / "feedback.jsonl")
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert log and all(r["error"] is None for r in log), [r["error"] for r in log if r["error"]]
    assert sum(int(r["queries"]) for r in rows) == len(log) and any(r["score"] for r in log)
    by_env = {}
    for r in log:  # an env is asked again only after its answer arrived: its steps come in order
        assert r["step"] > by_env.get(r["env"], -1)
        by_env[r["env"]] = r["step"]
