"""Real PPO (rsl-rl) on real robosuite Lift, with tiny budgets."""

import csv
import json
import os
import subprocess
import sys

import pytest
import yaml
from conftest import lafite, sets

from lafite_core.config import ConfigError
from lafite_core.feedback.loop import read_jsonl

TINY = [
    "env.num_envs=4",
    "env.workers=2",
    "env.horizon=20",
    "train.total_steps=256",
    "train.rsl_rl.num_steps_per_env=16",
    "train.rsl_rl.save_interval=2",
    "eval.episodes=3",
]


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "oracle"
    lafite("train", "configs/lift_oracle.yaml", *sets(TINY), "--out", str(out))
    return out


def test_run_directory_has_every_file(oracle_run):
    names = {p.name for p in oracle_run.iterdir()}
    for f in ("config.yaml", "metrics.csv", "feedback.jsonl", "eval.json", "curves.png", "code.json", "resume.pt"):
        assert f in names, f"{f} missing from {sorted(names)}"
    code = json.loads((oracle_run / "code.json").read_text())  # a plain `lafite train` run records its code too
    assert len(code["attempts"]) == 1 and code["source"] == code["attempts"][0] and "torch" in code["versions"]
    assert any(n.startswith("model_") and n.endswith(".pt") for n in names)
    assert any(n.startswith("events.out.tfevents") for n in names)
    cfg = yaml.safe_load((oracle_run / "config.yaml").read_text())
    assert cfg["env"]["num_envs"] == 4 and cfg["feedback"]["source"] == "rule_oracle"


def test_metrics_count_feedback(oracle_run):
    rows = list(csv.DictReader(open(oracle_run / "metrics.csv")))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]
    assert rows[-1]["env_steps"] == "256"
    for r in rows:
        q = int(r["queries"])
        # every_k with k = 4, 4 envs, 16 steps: 16 queries per iteration
        assert q == 16 and int(r["good"]) + int(r["bad"]) + int(r["neutral"]) == q
    assert sum(int(r["good"]) + int(r["bad"]) for r in rows) > 0
    assert any(r["success_rate"] != "" for r in rows)  # horizon 20: episodes end inside the run


def test_feedback_log_matches_metrics(oracle_run):
    rows = read_jsonl(oracle_run / "feedback.jsonl")
    metrics = list(csv.DictReader(open(oracle_run / "metrics.csv")))
    assert len(rows) == sum(int(r["queries"]) for r in metrics)
    assert {r["source"] for r in rows} == {"rule_oracle"}
    assert all(r["score"] in (-1, 0, 1) and r["scene_text"].startswith("Task: ") for r in rows)
    assert sum(r["score"] == 1 for r in rows) == sum(int(r["good"]) for r in metrics)


def test_eval_json(oracle_run):
    ev = json.loads((oracle_run / "eval.json").read_text())
    assert ev["episodes"] == 3 and len(ev["per_episode"]) == 3
    assert [e["seed"] for e in ev["per_episode"]] == [1_000_000, 1_000_001, 1_000_002]
    assert 0.0 <= ev["success_rate"] <= 1.0 and 1 <= ev["mean_episode_length"] <= 20


def test_lafite_eval_loads_checkpoint(oracle_run):
    before = json.loads((oracle_run / "eval.json").read_text())
    proc = lafite("eval", str(oracle_run), "--episodes", "2")
    summary = json.loads(proc.stdout)
    assert summary["episodes"] == 2 and summary["checkpoint"] == "model_3.pt"
    written = oracle_run / "eval-model_3-2ep.json"
    assert f"lafite: wrote {written}" in proc.stderr
    after = json.loads(written.read_text())
    # deterministic policy, same seeds: the reloaded checkpoint replays the run's own first two episodes
    assert after["per_episode"] == before["per_episode"][:2]
    assert json.loads((oracle_run / "eval.json").read_text()) == before  # the training's own result is kept
    refused = lafite("eval", str(oracle_run), "--output", str(oracle_run / "eval.json"), expect=2)
    assert "that is the training's own eval.json" in refused.stderr

    # --stochastic: actions sampled from the policy's Gaussian, seeded, into a file of its own
    proc = lafite("eval", str(oracle_run), "--episodes", "2", "--stochastic")
    sampled = json.loads((oracle_run / "eval-model_3-2ep-stochastic.json").read_text())
    assert json.loads(proc.stdout)["policy"] == sampled["policy"] == "stochastic" and after["policy"] == "deterministic"
    assert [e["seed"] for e in sampled["per_episode"]] == [e["seed"] for e in after["per_episode"]]
    import torch
    from tensordict import TensorDict

    from lafite_core.training.saved_runs import load_policy

    mean, sample = load_policy(oracle_run)[2], load_policy(oracle_run, stochastic=True)[2]
    td = TensorDict({"policy": torch.randn(3, mean.obs_dim)}, batch_size=[3])
    assert torch.equal(mean(td), mean(td)) and not torch.allclose(sample(td), sample(td))
    torch.manual_seed(7)
    first = sample(td)
    torch.manual_seed(7)
    assert torch.equal(sample(td), first)  # seeded, the same samples (evaluate_run seeds with eval.seed)


def test_eval_needs_no_teacher_plugin(oracle_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(oracle_run, run)
    cfg = (run / "config.yaml").read_text().replace("source: rule_oracle", "source: my_uninstalled_teacher")
    (run / "config.yaml").write_text(cfg)
    proc = lafite("eval", str(run), "--episodes", "1")
    assert json.loads(proc.stdout)["source"] == "my_uninstalled_teacher"


def test_resuming_a_finished_run_says_so_and_writes_nothing(oracle_run):
    before = {p.name: p.stat().st_mtime_ns for p in oracle_run.iterdir()}
    proc = lafite("train", "--out", str(oracle_run), "--resume")
    assert "is a finished run" in proc.stderr and "--resume --set train.total_steps=<more than" in proc.stderr
    assert {p.name: p.stat().st_mtime_ns for p in oracle_run.iterdir()} == before
    proc = lafite("train", "--out", str(oracle_run), "--resume", "--set", "feedback.weight=0.5", expect=2)
    assert "only train.total_steps may change; drop the --set to use the run's own" in proc.stderr


def test_baseline_has_no_queries(tmp_path):
    out = tmp_path / "baseline"
    lafite(
        "train",
        "configs/lift_baseline.yaml",
        *sets(TINY),
        "--set",
        "eval.episodes=1",
        "--out",
        str(out),
    )
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert rows and all(int(r["queries"]) == 0 for r in rows)
    assert (out / "feedback.jsonl").read_text() == ""
    ev = json.loads((out / "eval.json").read_text())
    assert ev["source"] == "none"


def test_refuses_to_overwrite_a_run(oracle_run):
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "train", "--out", str(oracle_run)], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "already holds a run" in proc.stderr


def test_a_directory_in_use_by_a_run_is_refused_to_a_second(tmp_path):
    from lafite_core.cli import _holds_run
    from lafite_core.training.resume import hold_run_dir

    out = tmp_path / "run"
    out.mkdir()
    with hold_run_dir(out):  # as a run training in it holds it
        proc = subprocess.run(
            [sys.executable, "-m", "lafite_core.cli", "train", "configs/lift_oracle.yaml", "--out", str(out)],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 2 and "another lafite run is training in it now" in proc.stderr
        with pytest.raises(ConfigError, match="another lafite run"), hold_run_dir(out):
            pass
    with hold_run_dir(out):  # released when the holder ends
        pass
    assert list(out.iterdir()) == []  # the refused run wrote nothing
    # a run killed while starting (metrics.csv's header, no checkpoint) holds nothing yet: start it again
    (out / "metrics.csv").write_text("iteration,env_steps\n")
    assert not _holds_run(out)
    (out / "metrics.csv").write_text("iteration,env_steps\n0,1024\n")
    assert _holds_run(out)


TIMING = {"steps_per_s", "wall_s", "collect_s", "learn_s", "mean_latency_s", "model_train_s", "model_predict_s"}


def test_same_seed_same_run(tmp_path):
    """Same config and seed in fresh processes: the same metrics, feedback records and evaluation,
    with a feedback model choosing the questions (the golden test pins the runs without one).

    Holds because a seeded reset fixes the whole robosuite world (object sizes included) in every
    worker, torch, NumPy and the teacher are seeded from ``train.seed``, and the model has its own
    generators and retrains on answer counts, never on the clock.
    """
    first_run, again = tmp_path / "first", tmp_path / "again"
    model = ["feedback.model={budget: 60, warmup: 10, retrain_every: 10}"]
    for out in (first_run, again):
        lafite("train", "configs/lift_oracle.yaml", *sets(TINY + model), "--out", str(out))

    def metrics(run):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(open(run / "metrics.csv"))]

    def feedback(run):
        return [{k: v for k, v in r.items() if k != "latency_s"} for r in read_jsonl(run / "feedback.jsonl")]

    assert metrics(again) == metrics(first_run)
    assert feedback(again) == feedback(first_run)
    rows = metrics(first_run)
    assert len(feedback(first_run)) == int(rows[-1]["model_questions"]) == 60  # the budget, all of it
    assert float(rows[-1]["model_verdicts"]) > 0 and int(rows[-1]["model_answers"]) == 60
    # replay keeps working when the model chooses the questions: the same questions, answers and model
    replayed = tmp_path / "replayed"
    replay = ["feedback.source=replay", f"feedback.options={{path: {first_run}}}"]
    lafite("train", "configs/lift_oracle.yaml", *sets(TINY + model + replay), "--out", str(replayed))
    key = lambda r: (r["env"], r["step"], r["score"])  # noqa: E731
    assert [key(r) for r in feedback(replayed)] == [key(r) for r in feedback(first_run)]
    model_columns = [k for k in rows[0] if k.startswith("model_")]
    assert [[r[k] for k in model_columns] for r in metrics(replayed)] == [[r[k] for k in model_columns] for r in rows]
    first, second = (json.loads((run / "eval.json").read_text()) for run in (first_run, again))
    assert second["per_episode"] == first["per_episode"]


def test_curves_say_when_no_episode_has_finished(tmp_path, monkeypatch):
    from lafite_core.training import plots
    from lafite_core.training.runner import METRICS_FIELDS

    path = tmp_path / "metrics.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRICS_FIELDS)
        w.writeheader()
        w.writerow({k: "" for k in METRICS_FIELDS} | {"iteration": 0, "env_steps": 1024, "episodes": 0})
    notes = []
    monkeypatch.setattr(plots, "no_episode_note", lambda ax, *a: notes.append(ax.get_title() or ax))
    out = plots.plot_run(path, tmp_path / "curves.png")
    assert out.stat().st_size > 5_000 and len(notes) == 3


def test_two_processes_saving_one_figure_each_get_a_whole_file(tmp_path):
    """Two sweeps writing one ``compare.png`` at once (a real case: two ``learners.py`` runs into one
    directory) each write a temp file of their own; neither renames the other's away."""
    import multiprocessing

    from lafite_core.training import plots

    png = tmp_path / "compare.png"
    ctx = multiprocessing.get_context("spawn")
    start = ctx.Barrier(2)  # both write at the same time, not one after the other's start-up
    procs = [ctx.Process(target=_save_many, args=(str(png), start)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list(tmp_path.glob(".compare.png*"))
    plots.save_figure(_figure(), png)  # and in a process of its own
    assert png.stat().st_size > 1_000
    # results written atomically get the mode of any file the user writes (not mkstemp's 0600)
    from lafite_core.atomic import write_atomic

    write_atomic(tmp_path / "summary.json", "{}")
    mask = os.umask(0o022)
    os.umask(mask)
    assert (tmp_path / "summary.json").read_text() == "{}"
    assert {(tmp_path / n).stat().st_mode & 0o777 for n in ("summary.json", "compare.png")} == {0o666 & ~mask}


def _figure():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1], [1, 0])
    return fig


def _save_many(png: str, start) -> None:
    from lafite_core.training import plots

    fig = _figure()
    start.wait(60)
    for _ in range(40):
        plots.save_figure(fig, png)


def test_plotting_leaves_a_notebooks_matplotlib_alone(tmp_path):
    import matplotlib
    import matplotlib.pyplot as plt

    from lafite_core.training import plots
    from lafite_core.training.runner import METRICS_FIELDS

    path = tmp_path / "metrics.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRICS_FIELDS)
        w.writeheader()
        w.writerow({k: "" for k in METRICS_FIELDS} | {"iteration": 0, "env_steps": 64, "episodes": 2} | {
            "success_rate": 0.5, "mean_env_return": 50.0, "mean_episode_length": 20.0})  # fmt: skip
    before = matplotlib.get_backend()
    mine = plt.figure()  # a figure the user has open
    plots.plot_run(path, tmp_path / "curves.png")
    assert matplotlib.get_backend() == before and plt.get_fignums() == [mine.number]
    plt.close(mine)


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.rsl_rl.algorithm.class_name=NoSuchPPO", "train.rsl_rl: rsl-rl rejected the settings"),
        ("train.rsl_rl.algorithm.learning_rat=0.001", "train.rsl_rl: rsl-rl rejected the settings: TypeError"),
        (
            "train.rsl_rl.num_step_per_env=16",
            "train.rsl_rl.num_step_per_env: unknown key (rsl-rl would ignore it); "
            "valid keys are ['actor', 'algorithm', 'check_for_nan', 'critic', 'logger',",
        ),  # fmt: skip
        ("feedback.rules.move=far", "feedback.rules.move: expected a number, received 'far'"),
        ("feedback.schedule.k=0", "feedback.schedule"),
    ],
)
def test_a_config_error_leaves_no_run_directory(tmp_path, override, message):
    out = tmp_path / "run"
    proc = lafite("train", "configs/lift_oracle.yaml", "--set", override, "--out", str(out), expect=2)
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_the_run_says_how_many_questions_it_will_ask(tmp_path):
    proc = lafite("train", "configs/lift_oracle.yaml", *sets(TINY), "--out", str(tmp_path / "run"))
    # 4 envs x 64 steps, every 4th step of each 20-step episode (its last step is a 4th one too)
    assert "lafite: rule_oracle will be asked about 64 questions (every_k k=4 over 64 steps of 4 envs)" in proc.stderr
    asked = len(read_jsonl(tmp_path / "run" / "feedback.jsonl"))
    assert asked == 64


def test_a_person_is_told_the_share_they_answer(capsys):
    from lafite_core.config import config_from_dict
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.feedback.human import AllEnvs
    from lafite_core.feedback.schedulers import EveryK
    from lafite_core.training.questions import say_questions
    from lafite_keyboard_human.teacher import KeyboardTeacher

    cfg = config_from_dict({"feedback": {"source": "keyboard_human"}, "train": {"total_steps": 20_000}})
    person = KeyboardTeacher.__new__(KeyboardTeacher)  # no terminal in a test: only the counting is used
    person.envs, person.max_per_step = {0}, 1
    say_questions(cfg, person, EveryK(16, 4), steps=1250)
    err = capsys.readouterr().err
    assert "keyboard_human will be asked about 312 questions (every_k k=4 over 1,250 steps of 16 envs;" in err
    assert "it answers about 312 of 4,992 scheduled)" in err
    # lift_human.yaml: a feedback model chooses 200 of every env's queries, the model answers the rest
    from lafite_core.feedback.asking import make_asker
    from lafite_core.feedback.model import BUILTIN

    model = make_asker(BUILTIN_TASKS["lift"], {"budget": 200, "profile": "decreasing"}, BUILTIN, seed=0)
    person.envs = AllEnvs()
    cfg = config_from_dict({"feedback": {"source": "keyboard_human"}, "env": {"num_envs": 32}})
    say_questions(cfg, person, EveryK(32, 4), steps=6272, model=model)
    err = capsys.readouterr().err
    assert "the teacher is asked 200 questions of about 50,176 scheduled (decreasing, chosen by disagreement)" in err
    assert "until it has 50 answers the questions are chosen at random and the model says neutral" in err
    assert "keyboard_human will be asked about 200 questions" in err
    # a person's time, before training: 200 answers at a few seconds each
    assert "at 3-10 s an answer that is about 10-33 min of answering for keyboard_human" in err


def test_no_evaluation_episodes_is_said_not_crashed(tmp_path):
    proc = lafite("train", "configs/lift_oracle.yaml", *sets(TINY), "--set", "eval.episodes=0", "--out", str(tmp_path))
    assert "lafite: trained; no evaluation (eval.episodes: 0)" in proc.stderr
    assert json.loads((tmp_path / "eval.json").read_text())["episodes"] == 0


def test_an_asynchronous_run_says_its_count_is_an_upper_bound(capsys):
    from lafite_core.config import config_from_dict
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.feedback.schedulers import EveryK
    from lafite_core.training.questions import say_questions
    from lafite_rule_oracle import RuleOracle

    cfg = config_from_dict({"feedback": {"asynchronous": True}, "env": {"num_envs": 4}})
    say_questions(cfg, RuleOracle(BUILTIN_TASKS["lift"]), EveryK(4, 4), steps=64)
    err = capsys.readouterr().err
    assert "will be asked about 64 questions" in err and "at most that many: asked asynchronously" in err
