"""A teacher that is not there is never silent: the check before training, the error rate during it."""

import csv
import json
import logging
import subprocess
import sys

import pytest
from openai_server import FakeOpenAI

from lafite_core.config import config_from_dict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import probe_query
from lafite_core.feedback.sources import TeacherUnavailable
from lafite_core.training.resume import RESUME_FILE
from lafite_core.training.train import train
from lafite_rule_oracle.oracle import judge_transition

DEAD = "http://127.0.0.1:9/v1"


def tiny(options, steps=128, **feedback):
    return config_from_dict(
        {
            "env": {"num_envs": 4, "workers": 2, "horizon": 20},
            "feedback": {"source": "llm_openai", "options": {"tools": "none", **options}, **feedback},
            "train": {"total_steps": steps, "rsl_rl": {"num_steps_per_env": 16, "save_interval": 100}},
            "eval": {"episodes": 1},
        }
    )


FAST_FAIL = {"retries": 0, "timeout_s": 2.0, "breaker_failures": 1000}


@pytest.mark.parametrize("name", sorted(BUILTIN_TASKS))
def test_the_probe_is_a_good_move_on_every_task(name):
    task = BUILTIN_TASKS[name]
    q = probe_query(task, describe_transition)
    assert judge_transition(task, q.transition)[0] == 1
    assert q.task == name and task.reach in q.scene_text


def test_no_server_stops_before_training_with_one_line(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(TeacherUnavailable) as exc:
        train(tiny({"base_url": DEAD}), out, progress=False)
    msg = str(exc.value)
    assert msg.startswith(f"llm_openai at {DEAD} (model 'judge'): no server answers (ConnectError)")
    assert "feedback.check: false" in msg and "\n" not in msg
    assert not out.exists()  # no empty run directory left behind


def test_cli_names_the_url_and_exits_2(tmp_path):
    args = ["train", "--set", "feedback.source=llm_openai", "--set", f"feedback.options.base_url={DEAD}"]
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", *args, "--out", str(tmp_path / "r"), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("lafite")]
    assert len(lines) == 1 and lines[0].startswith(f"lafite: error: llm_openai at {DEAD}"), proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_model_the_server_does_not_serve(tmp_path):
    server = FakeOpenAI(models=["smollm2"])
    try:
        with pytest.raises(TeacherUnavailable, match=r"does not serve this model; it serves \['smollm2'\]"):
            train(tiny({"base_url": server.base_url}), tmp_path / "run", progress=False)
        assert server.requests == []  # it stopped at the model list, before any chat request
    finally:
        server.close()


def test_an_answer_that_does_not_parse(tmp_path):
    server = FakeOpenAI(default=("reply", "I cannot tell from this."), models=["judge"])
    try:
        with pytest.raises(
            TeacherUnavailable,
            match=r"neither good nor bad move: 'I cannot tell from this.' \(it says neither \"good move\" nor",
        ):
            train(tiny({"base_url": server.base_url}), tmp_path / "run", progress=False)
        assert len(server.requests) == 1 and "Gripper" in server.requests[0]["messages"][-1]["content"]
    finally:
        server.close()


def test_opting_out_trains_and_reports_every_error(tmp_path, caplog):
    out = tmp_path / "run"
    with caplog.at_level(logging.WARNING, logger="lafite.training"):
        result = train(tiny({"base_url": DEAD, **FAST_FAIL}, check=False, max_error_rate=1.0), out, progress=False)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    queries = sum(int(r["queries"]) for r in rows)
    assert queries == 32 and result.teacher_errors == queries
    assert "connection failed" in result.first_teacher_error
    ev = json.loads((out / "eval.json").read_text())
    assert ev["teacher_errors"] == queries and ev["first_teacher_error"] == result.first_teacher_error
    warnings = [r.getMessage() for r in caplog.records if "queries failed" in r.getMessage()]
    assert len(warnings) == 1 and "32 of the last 32 queries failed" in warnings[0]


def test_max_error_rate_stops_resumably_and_the_run_resumes(tmp_path):
    server = FakeOpenAI(models=["judge"])
    port, url = server.port, server.base_url
    server.close()  # the port is free: every query fails
    out = tmp_path / "run"
    cfg = tiny({"base_url": url, **FAST_FAIL}, steps=256, check=False, max_error_rate=0.5)
    result = train(cfg, out, progress=False)
    assert result.outcome == "failing" and result.resumable and "exceeds feedback.max_error_rate 0.5" in result.reason
    assert "connection failed" in result.reason
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [r["iteration"] for r in rows] == ["0", "1"]  # stopped once 32 >= 20 queries had all failed
    assert (out / RESUME_FILE).is_file() and not (out / "eval.json").exists()
    server = FakeOpenAI(models=["judge"], port=port)
    try:
        done = train(cfg, out, progress=False, resume=True)
    finally:
        server.close()
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [r["iteration"] for r in rows] == ["0", "1", "2", "3"] and done.outcome == "evaluated"
    assert done.teacher_errors == 32  # the errors before the stop are kept across the resume
    assert all(r["teacher_errors"] == "0" for r in rows[2:])


def test_a_teacher_that_abstains_by_its_own_rule_starts(tmp_path, capfd):
    # log-probabilities 0.6 / 0.4: a margin of 0.2, under min_margin 0.999: every answer abstains
    lp = ("logprobs", "good move", [("good", -0.51, {"good": -0.51, "bad": -0.92})])
    server = FakeOpenAI(default=lp, models=["judge"])
    try:
        options = {"base_url": server.base_url, "verdict": "logprobs", "min_margin": 0.999}
        train(tiny(options, steps=64), tmp_path / "run", progress=False)
    finally:
        server.close()
    assert "test query: abstained, P(good) 0.60 vs P(bad) 0.40 under min_margin 0.999" in capfd.readouterr().err
    rows = [json.loads(line) for line in open(tmp_path / "run" / "feedback.jsonl")]
    assert rows and all(r["score"] == 0 and r["error"] is None and abs(r["info"]["p_good"] - 0.6) < 0.01 for r in rows)


def test_self_consistency_with_a_high_min_agreement_starts(tmp_path):
    server = FakeOpenAI(default=("reply", "good move"), models=["judge"])
    try:
        options = {"base_url": server.base_url, "samples": 3, "temperature": 0.7, "min_agreement": 1.0}
        train(tiny(options, steps=64), tmp_path / "run", progress=False)
    finally:
        server.close()
    rows = [json.loads(line) for line in open(tmp_path / "run" / "feedback.jsonl")]
    assert rows and all(r["info"]["agreement"] == 1.0 for r in rows)


def test_smollm2_abstaining_by_logprobs_starts_and_records_them(llama_server, tmp_path, capfd):
    options = {
        "base_url": llama_server,
        "verdict": "logprobs",
        "min_margin": 0.999,
        "constrain": "grammar",
        "timeout_s": 120.0,
    }
    cfg = tiny(options, steps=32)
    train(cfg, tmp_path / "run", progress=False)
    err = capfd.readouterr().err
    rows = [json.loads(line) for line in open(tmp_path / "run" / "feedback.jsonl")]
    assert rows and all("p_good" in r["info"] and "margin" in r["info"] for r in rows)
    assert all(r["score"] == 0 for r in rows if abs(r["info"]["margin"]) <= 0.999)
    assert "test query: abstained" in err or all(abs(r["info"]["margin"]) > 0.999 for r in rows)


def test_by_default_a_teacher_that_fails_every_query_stops_the_run(tmp_path):
    out = tmp_path / "run"
    result = train(tiny({"base_url": DEAD, **FAST_FAIL}, steps=256, check=False), out, progress=False)
    assert result.outcome == "failing" and result.resumable and "exceeds feedback.max_error_rate 0.9" in result.reason
    assert not (out / "eval.json").exists()  # it never looks like a finished teacher run
