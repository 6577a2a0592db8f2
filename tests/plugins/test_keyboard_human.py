"""The keyboard teacher driven through a real pseudo-terminal, and replay of recorded sessions."""

import csv
import json
import os
import pty
import select
import subprocess
import sys
import time

from conftest import lafite, sets

from lafite_core.feedback.loop import read_jsonl
from lafite_core.training.runner import METRICS_FIELDS

HUMAN = [
    "feedback.source=keyboard_human",
    "feedback.options={timeout_s: 1.5, envs: [0], max_per_step: 1}",
    "feedback.schedule={name: every_k, k: 4}",
    "feedback.model={}",  # every scheduled query about env 0 goes to the person
    "env.num_envs=2",
    "env.workers=1",
    "env.horizon=20",
    "train.total_steps=100000",
    "train.rsl_rl.num_steps_per_env=8",
    "eval.episodes=1",
]
PROMPT = b"[g] good move"


def person(out, script, overrides=HUMAN, resume=False):
    """Run ``lafite train configs/lift_human.yaml`` in a pty, typing ``script[i]`` at the i-th
    prompt (``None``: type nothing, let it time out); return (exit status, what the terminal showed).
    ``resume``: ``lafite train --out OUT --resume`` instead (with its progress lines)."""
    args = [sys.executable, "-m", "lafite_core.cli", "train"]
    if resume:
        args += ["--out", str(out), "--resume"]
    else:
        args += ["configs/lift_human.yaml", *sets(overrides), "--no-progress", "--out", str(out)]
    pid, fd = pty.fork()
    if pid == 0:  # the child: lafite with the pty as its terminal
        os.execvp(args[0], args)
    buf, prompts, deadline = b"", 0, time.time() + 240
    while time.time() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
        while prompts < len(script) and buf.count(PROMPT) > prompts:
            keys = script[prompts]
            prompts += 1
            if keys:
                time.sleep(0.2)
                for k in keys:  # a byte string types its bytes one by one; a list types each item at once
                    os.write(fd, k if isinstance(k, bytes) else bytes([k]))
                    time.sleep(0.1)
    _, status = os.waitpid(pid, 0)
    return status, buf.decode(errors="replace")


def test_keys_become_verdicts_invalid_ignored_timeout_neutral_quit_saves(tmp_path):
    out = tmp_path / "human"
    # what the person types at each prompt; None: type nothing (the prompt times out)
    status, text = person(out, [b"xg", b"b", b" ", None, b"q"])
    assert os.WEXITSTATUS(status) == 0, text[-2000:]
    assert "key 'x' ignored" in text
    assert "no answer in 1.5 s: neutral" in text
    assert "stopped (keyboard_human: the teacher pressed quit)" in text

    rows = read_jsonl(out / "feedback.jsonl")
    assert [r["score"] for r in rows] == [1, -1, 0, 0]
    assert [r["info"].get("key") for r in rows] == ["g", "b", " ", None]
    assert rows[3]["info"]["timeout"] == 1
    assert all(r["source"] == "keyboard_human" and r["env"] == 0 for r in rows)
    assert rows[0]["info"]["reaction_s"] > 0
    assert rows[0]["scene_text"] in text.replace("\r", "")  # the person saw exactly the logged scene text
    # the header counts steps as the scene text does ("Step 4 of the episode" is episode step 4)
    first = rows[0]["episode_step"]
    assert f"episode step {first} (run step {rows[0]['step'] + 1})" in text
    assert f"Step {first} of the episode" in rows[0]["scene_text"]
    metrics = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(m["iteration"]) for m in metrics] == [0, 1]
    assert sum(int(m["queries"]) for m in metrics) == 4
    assert (out / "model_1.pt").exists()
    assert not (out / "eval.json").exists()


def test_ctrl_c_ends_the_open_question_neutral_and_stops_after_the_step(tmp_path):
    out = tmp_path / "stop"
    long_wait = "feedback.options={timeout_s: 300, envs: [0], max_per_step: 1}"  # a stop must not wait for it
    status, text = person(out, [b"g", b"\x03"], [*HUMAN, long_wait])
    assert os.WEXITSTATUS(status) == 130, text[-2000:]
    assert "the run is stopping: no answer, neutral" in text
    rows = read_jsonl(out / "feedback.jsonl")
    assert [r["score"] for r in rows] == [1, 0]
    assert rows[1]["info"] == {"timeout": 1, "stopped": 1} and rows[1]["latency_s"] < 300
    assert (out / "resume.pt").exists()


def test_a_person_gives_advice_with_arrow_keys_before_the_verdict(tmp_path):
    out = tmp_path / "advice"
    # up + close, then good; the viewer's left, then bad; in one burst (fast typing, a paste): down as a
    # terminal in application cursor mode sends it, a Ctrl+up (ignored), good; no advice, then skip; quit
    script = [[b"\x1b[A", b"c", b"g"], [b"\x1b[D", b"b"], [b"\x1bOB\x1b[1;5Ag"], b" ", b"q"]
    status, text = person(out, script, [*HUMAN, "feedback.advice=reward"])
    assert os.WEXITSTATUS(status) == 0, text[-2000:]
    assert "[arrows] up/down/left/right" in text and "advice: up" in text and "advice: close" in text
    rows = read_jsonl(out / "feedback.jsonl")
    assert [r["score"] for r in rows] == [1, -1, 1, 0]
    assert [r.get("advice") for r in rows] == [[0, 0, 1, 1], [0, -1, 0, 0], [0, 0, -1, 0], None]


def test_a_person_teaches_through_the_feedback_model(tmp_path):
    """lift_human.yaml's way: the model picks the questions (any env), the person answers them, the
    model answers the rest."""
    out = tmp_path / "human_model"
    model = HUMAN[:1] + [
        "feedback.options={timeout_s: 20, envs: all, max_per_step: 1}",
        HUMAN[2],
        "feedback.model={budget: 3000, warmup: 2, retrain_every: 1, steps: 20}",
    ] + HUMAN[4:]  # fmt: skip
    status, text = person(out, [b"g", b"b", b"g", b"q"], model)
    assert os.WEXITSTATUS(status) == 0, text[-2000:]
    rows = read_jsonl(out / "feedback.jsonl")
    assert [r["score"] for r in rows] == [1, -1, 1] and all(r["source"] == "keyboard_human" for r in rows)
    metrics = list(csv.DictReader(open(out / "metrics.csv")))
    assert int(metrics[-1]["model_answers"]) == 3
    assert sum(int(m["model_verdicts"]) for m in metrics) > 0  # it answered the queries the person was not asked


def test_a_quit_session_resumes_with_its_tally_and_says_what_is_left(tmp_path):
    out = tmp_path / "human"
    status, text = person(out, [b"g", b"b", b"q"])
    assert os.WEXITSTATUS(status) == 0 and f"resume with: lafite train --out {out} --resume" in text, text[-1500:]
    status, text = person(out, [b"g", b"q"], resume=True)
    assert os.WEXITSTATUS(status) == 0, text[-2000:]
    assert "keyboard_human was asked 2 questions before the interruption (2 answered); about " in text
    assert "so far: 1 good, 1 bad, 0 skipped, 0 timed out" in text  # the tally goes on from the first session
    assert "| question 3 of about " in text and "step/s" not in text  # no progress bar over the questions
    assert [r["score"] for r in read_jsonl(out / "feedback.jsonl")] == [1, -1, 1]
    # a replay of the resumed recording says before training that it cannot match it to its end
    proc = lafite(
        "train", "configs/lift_human.yaml", *sets([*HUMAN[2:], "train.total_steps=64"]),
        "--set", "feedback.source=replay", "--set", f"feedback.options={{path: {out}}}",
        "--no-progress", "--out", str(tmp_path / "replayed"),
    )  # fmt: skip
    assert "was interrupted and resumed (2 attempts in its code.json)" in proc.stderr


def test_without_a_terminal_it_fails_at_start():
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "train", "configs/lift_human.yaml", "--out", "/tmp/never"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "keyboard_human needs an interactive terminal" in proc.stderr and "Traceback" not in proc.stderr


TINY = [
    "env.num_envs=4",
    "env.workers=2",
    "env.horizon=20",
    "train.total_steps=128",
    "train.rsl_rl.num_steps_per_env=16",
    "eval.episodes=2",
]
# the metrics a replay reproduces: success_rate ... neutral (not timings, tokens or losses)
COMPARED = METRICS_FIELDS[METRICS_FIELDS.index("success_rate") : METRICS_FIELDS.index("neutral") + 1]


def test_replay_reproduces_verdicts_and_metrics(tmp_path):
    rec, rep, other = tmp_path / "recorded", tmp_path / "replayed", tmp_path / "other_seed"
    lafite("train", "configs/lift_oracle.yaml", *sets(TINY), "--no-progress", "--out", str(rec))
    lafite(
        "train",
        "configs/lift_oracle.yaml",
        *sets(TINY),
        "--set",
        "feedback.source=replay",
        "--set",
        f"feedback.options={{path: {rec}}}",
        "--no-progress",
        "--out",
        str(rep),
    )
    a, b = read_jsonl(rec / "feedback.jsonl"), read_jsonl(rep / "feedback.jsonl")
    assert [(r["env"], r["step"], r["score"]) for r in a] == [(r["env"], r["step"], r["score"]) for r in b]
    assert {r["source"] for r in b} == {"replay:rule_oracle"}
    ma, mb = list(csv.DictReader(open(rec / "metrics.csv"))), list(csv.DictReader(open(rep / "metrics.csv")))
    assert [[r[k] for k in COMPARED] for r in ma] == [[r[k] for k in COMPARED] for r in mb]
    assert (
        json.loads((rec / "eval.json").read_text())["per_episode"]
        == json.loads((rep / "eval.json").read_text())["per_episode"]
    )
    # a rerun that diverges (another seed and more steps) says how many queries missed
    proc = lafite(
        "train",
        "configs/lift_oracle.yaml",
        *sets(TINY),
        "--set",
        "train.total_steps=192",
        "--set",
        "feedback.source=replay",
        "--set",
        f"feedback.options={{path: {rec}}}",
        "--no-progress",
        "--out",
        str(other),
    )
    assert "queries had no recorded verdict" in proc.stderr
    assert "replay: 16 of 48 queries had no recorded verdict" in proc.stderr


def test_replay_asks_only_what_the_recorded_person_was_asked(tmp_path):
    """A person is shown env 0 (or one env per step): the other envs' queries are not asked again."""
    from dataclasses import replace

    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.feedback.describe import describe_transition
    from lafite_core.feedback.loop import probe_query
    from lafite_core.feedback.replay import ReplaySource

    rows = [{"env": 0, "step": 3, "score": 1, "source": "keyboard_human"}, {"env": 1, "step": 7, "score": -1}]
    (tmp_path / "feedback.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    replay = ReplaySource(str(tmp_path))
    q = probe_query(BUILTIN_TASKS["lift"], describe_transition)
    asked = [(0, 3), (1, 3), (2, 3), (1, 7), (0, 7), (3, 11), (0, 11)]
    got = replay.judge([replace(q, env_index=e, step=s) for e, s in asked])
    scores = [None if v is None else (v.score, v.error) for v in got]
    # (1, 3) and (0, 7): the person answered about another env at that step; env 2 and 3: never shown
    assert scores == [(1, None), None, None, (-1, None), None, None, (0, "no recorded verdict")]
    assert (replay.asked, replay.misses) == (3, 1)


def test_a_non_ascii_key_is_read_whole():
    from lafite_core.envs.tasks import builtin_task
    from lafite_core.feedback.human import HumanOptions
    from lafite_keyboard_human.teacher import KeyboardTeacher

    master, slave = os.openpty()
    with os.fdopen(slave, "r") as tty_in:
        teacher = KeyboardTeacher(builtin_task("lift"), HumanOptions(keys={"good": "ü", "bad": "é"}), stdin=tty_in)
        with teacher._keys():
            os.write(master, "üé€g".encode())  # 2, 2, 3 and 1 bytes
            assert [teacher._read_key(1.0) for _ in range(4)] == ["ü", "é", "€", "g"]
            assert teacher._read_key(0.05) is None
            os.write(master, b"\xe9g")  # Latin-1 "é" then "g": the "g" is not swallowed as a continuation
            assert [teacher._read_key(1.0) for _ in range(2)] == ["\ufffd", "g"]
    os.close(master)


def test_a_question_due_while_the_run_is_stopping_is_neither_shown_nor_waited_for():
    import io

    from lafite_core.envs.tasks import builtin_task
    from lafite_core.feedback.human import HumanOptions
    from lafite_core.feedback.sources import set_run_stopping
    from lafite_core.values import Query, SceneState, Transition
    from lafite_keyboard_human.teacher import KeyboardTeacher

    scene = SceneState(objects={"gripper": (0, 0, 1), "cube": (0, 0, 0.8)}, gripper_opening=0.08, step=3)
    queries = [Query(env, 7, "lift", Transition(scene, scene), "the scene") for env in (0, 1)]
    master, slave = os.openpty()
    shown = io.StringIO()
    with os.fdopen(slave, "r") as tty_in:
        options = HumanOptions(envs="all", max_per_step=2)
        teacher = KeyboardTeacher(builtin_task("lift"), options, stdin=tty_in, out=shown)
        set_run_stopping(True)
        try:
            t0 = time.monotonic()
            verdicts = teacher.judge(queries)
        finally:
            set_run_stopping(False)
    os.close(master)
    assert time.monotonic() - t0 < 0.5  # neither the 30 s timeout nor a key poll is waited for
    assert [(v.score, v.info) for v in verdicts] == [(0, {"timeout": 1, "stopped": 1})] * 2
    assert shown.getvalue() == ""  # no question printed for a person who already pressed Ctrl-C
