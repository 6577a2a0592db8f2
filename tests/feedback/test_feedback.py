"""The feedback loop with small honest sources: reference state, failures, logging."""

import json
import threading

import numpy as np
import pytest

from lafite_core import FeedbackSource, SceneState, Verdict
from lafite_core.config import ConfigError, config_from_dict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import FeedbackLog, FeedbackLoop, combine_rewards, read_jsonl
from lafite_core.feedback.schedulers import EveryK
from lafite_rule_oracle import RuleOracle

LIFT = BUILTIN_TASKS["lift"]


def scene(z, step=0):
    return SceneState(objects={"gripper": (0.0, 0.0, z), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)}, step=step)


class Recorder(FeedbackSource):
    name = "recorder"

    def __init__(self, scores):
        self.scores = list(scores)
        self.seen = []

    def judge(self, queries):
        self.seen.extend(queries)
        return [Verdict(self.scores.pop(0), text="x", source=self.name) for _ in queries]


class Broken(FeedbackSource):
    name = "broken"

    def judge(self, queries):
        raise ConnectionError("server down")


def drive(loop, zs):
    loop.start([scene(zs[0])])
    out = []
    for t, z in enumerate(zs[1:]):
        r = loop.process(t, np.zeros((1, 4)), np.zeros(1), [scene(z, t + 1)], np.array([False]), [None])
        out.append(float(r[0]))
    return out


def test_anchor_moves_only_on_non_neutral_verdicts():
    src = Recorder([0, 1, 0])
    loop = FeedbackLoop(LIFT, source=src, scheduler=EveryK(1, k=1), describe=describe_transition, num_envs=1)
    drive(loop, [1.0, 0.99, 0.98, 0.97])
    befores = [q.transition.before.position("gripper")[2] for q in src.seen]
    assert befores == [1.0, 1.0, 0.98]  # neutral keeps the anchor at 1.0; +1 moves it to 0.98


def test_since_last_query_moves_every_time():
    src = Recorder([0, 1, 0])
    loop = FeedbackLoop(
        LIFT,
        source=src,
        scheduler=EveryK(1, k=1),
        reference="since_last_query",
        describe=describe_transition,
        num_envs=1,
    )
    drive(loop, [1.0, 0.99, 0.98, 0.97])
    assert [q.transition.before.position("gripper")[2] for q in src.seen] == [1.0, 0.99, 0.98]


class FailsSecond(Recorder):
    """Answers, then fails one query (a timeout), then answers."""

    def judge(self, queries):
        self.seen.extend(queries)
        failed = len(self.seen) == 2
        return [Verdict(0, error="timed out", source=self.name) if failed else Verdict(0, source=self.name)]


def test_a_failed_query_is_no_answer_and_moves_no_reference():
    src = FailsSecond([])
    loop = FeedbackLoop(
        LIFT, source=src, scheduler=EveryK(1, k=1), reference="since_last_query", describe=describe_transition,
        num_envs=1,
    )  # fmt: skip
    drive(loop, [1.0, 0.99, 0.98, 0.97])
    # answered at 0.99 (moves to it), failed at 0.98 (stays): the third question starts from 0.99
    assert [q.transition.before.position("gripper")[2] for q in src.seen] == [1.0, 0.99, 0.99]


def test_weight_and_schedule():
    src = Recorder([1, -1])
    loop = FeedbackLoop(
        LIFT,
        source=src,
        scheduler=EveryK(1, k=2, at_episode_end=False),
        weight=0.5,
        describe=describe_transition,
        num_envs=1,
    )
    rewards = drive(loop, [1.0, 0.99, 0.98, 0.97, 0.96])
    assert rewards == [0.0, 0.5, 0.0, -0.5]
    assert combine_rewards(np.array([100.0]), np.array([1]), 2.0).tolist() == [102.0]


def test_failing_teacher_yields_zero_is_counted_and_logged(tmp_path):
    log = FeedbackLog(tmp_path / "feedback.jsonl")
    loop = FeedbackLoop(
        LIFT, source=Broken(), scheduler=EveryK(1, k=1), describe=describe_transition, log=log, num_envs=1
    )
    rewards = drive(loop, [1.0, 0.9, 0.8])
    log.close()
    assert rewards == [0.0, 0.0]
    stats = loop.pop_stats()
    assert stats.errors == 2 and stats.queries == 2 and stats.neutral == 2
    rows = read_jsonl(tmp_path / "feedback.jsonl")
    assert [r["error"] for r in rows] == ["ConnectionError: server down"] * 2


def test_log_records_scene_text_and_verdict(tmp_path):
    log = FeedbackLog(tmp_path / "feedback.jsonl")
    loop = FeedbackLoop(
        LIFT, source=RuleOracle(LIFT), scheduler=EveryK(1, k=1), describe=describe_transition, log=log, num_envs=1
    )
    drive(loop, [1.0, 0.95])
    log.close()
    (row,) = read_jsonl(tmp_path / "feedback.jsonl")
    assert row["score"] == 1 and row["verdict"] == "good" and row["source"] == "rule_oracle"
    assert "Distance gripper -> cube: 0.170 m -> 0.120 m (decreased by 5.0 cm)" in row["scene_text"]
    assert row["env"] == 0 and row["step"] == 0 and row["latency_s"] >= 0


def test_log_appends_and_torn_last_line_is_tolerated(tmp_path, caplog):
    path = tmp_path / "feedback.jsonl"
    path.write_text(json.dumps({"a": 1}) + "\n")
    log = FeedbackLog(path)
    log.write([{"a": 2}])
    log.close()
    with open(path, "a") as fh:
        fh.write('{"a": 3, "tor')
    assert [r["a"] for r in read_jsonl(path)] == [1, 2]
    assert "torn last line" in caplog.text


def test_episode_end_resets_anchor_to_next_episode():
    src = Recorder([0, 0])
    loop = FeedbackLoop(LIFT, source=src, scheduler=EveryK(1, k=1), describe=describe_transition, num_envs=1)
    loop.start([scene(1.0)])
    loop.process(0, np.zeros((1, 4)), np.zeros(1), [scene(0.9, 1)], np.array([True]), [scene(0.5)])
    loop.process(1, np.zeros((1, 4)), np.zeros(1), [scene(0.4, 1)], np.array([False]), [None])
    assert src.seen[1].transition.before.position("gripper")[2] == 0.5


def test_scene_text_tells_the_gripper_command_from_the_fingers():
    """A person reading "closed" with the fingers 4.6 cm apart and "open" at 3.7 cm was confused: the
    command flips at once, the fingers take ~5 steps; the text says both."""
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.feedback.describe import describe_transition
    from lafite_core.values import SceneState, Transition

    objects = {"gripper": (0, 0, 0.85), "cube": (0, 0, 0.83), "goal": (0, 0, 0.93)}
    a = SceneState(objects=objects, gripper_opening=0.078)
    b = SceneState(objects=objects, gripper_opening=0.058, gripper_closed=True, step=4)
    text = describe_transition(BUILTIN_TASKS["lift"], Transition(a, b))
    assert "Gripper command: close (was open); fingers 5.8 cm apart (closing, were 7.8 cm)." in text
    text = describe_transition(BUILTIN_TASKS["lift"], Transition(b, b))
    assert "Gripper command: close (unchanged); fingers 5.8 cm apart (still, were 5.8 cm)." in text


def test_scene_text_gives_the_carry_along_the_way_over_the_obstacle():
    """Stack: lifting cubeA beside cubeB toward ``clearance_z`` is progress for the oracle, and the
    text an LLM reads says the distance to the goal decreased (along the straight line it grew)."""
    from lafite_core.values import Transition
    from lafite_rule_oracle.oracle import judge_transition

    task = BUILTIN_TASKS["stack"]

    def scene(z, step=0):
        objects = {"gripper": (0.09, 0, z + 0.01), "cubeA": (0.09, 0, z), "cubeB": (0, 0, 0.825), "goal": (0, 0, 0.87)}
        return SceneState(objects=objects, grasped=True, gripper_closed=True, measures={"clearance_z": 0.90}, step=step)

    lifted = Transition(scene(0.87), scene(0.90, step=4))  # at the goal's height, up to the clearance
    assert lifted.after.distance("cubeA", "goal") > lifted.before.distance("cubeA", "goal")  # straight: farther
    text = describe_transition(task, lifted)
    assert (
        "Distance cubeA -> goal along the way over the obstacles (up to 0.900 m, across, down): "
        "0.150 m -> 0.120 m (decreased by 3.0 cm)." in text
    ), text
    assert "clearance_z" not in text  # explained in the distance line, not a bare measure
    assert judge_transition(task, lifted)[0] == 1
    # no clearance reported (Lift): the straight line, as before
    objects = {"gripper": (0, 0, 0.85), "cube": (0, 0, 0.84), "goal": (0, 0, 0.93)}
    plain = describe_transition(
        BUILTIN_TASKS["lift"], Transition(SceneState(objects=objects), SceneState(objects=objects))
    )
    assert "Distance cube -> goal: 0.090 m -> 0.090 m (unchanged)." in plain


class Gated(FeedbackSource):
    """Answers only once ``release`` is set (a slow server)."""

    name = "gated"

    def __init__(self, scores):
        self.scores, self.seen, self.release = list(scores), [], threading.Event()

    def judge(self, queries):
        assert self.release.wait(10)
        self.seen.extend(queries)
        return [Verdict(self.scores.pop(0), text="x", source=self.name) for _ in queries]


def test_asynchronous_asking_steps_on_and_credits_each_verdict_to_the_step_it_judged(tmp_path):
    src, log = Gated([1, -1]), FeedbackLog(tmp_path / "feedback.jsonl")
    loop = FeedbackLoop(
        LIFT, source=src, scheduler=EveryK(1, k=1), describe=describe_transition, num_envs=1, weight=0.5, log=log,
        asynchronous=True,
    )  # fmt: skip
    loop.start([scene(1.0)])

    def step(t, z):
        return float(loop.process(t, np.zeros((1, 4)), np.zeros(1), [scene(z, t + 1)], np.array([False]), [None])[0])

    # the teacher has not answered: training steps on, the env is not asked again, no reward yet
    assert [step(t, z) for t, z in enumerate([0.95, 0.9, 0.85])] == [0.0, 0.0, 0.0]
    assert src.seen == [] and len(loop.pending.batches) == 1
    src.release.set()
    assert loop.pop_credits() == [(0, 0, 0, 0.5)]  # before PPO's update: credited to step 0, which it judged
    step(3, 0.8)  # asked again; the +1 moved the anchor to the scene it judged (step 0's)
    assert loop.pop_credits() == [(0, 3, 3, -0.5)]
    assert src.seen[1].transition.before.position("gripper")[2] == 0.95
    log.close()
    assert [(r["step"], r["score"]) for r in read_jsonl(tmp_path / "feedback.jsonl")] == [(0, 1), (3, -1)]
    assert loop.pop_stats().queries == 2
    with pytest.raises(ConfigError, match="asynchronous: true does not combine with credit: spread"):
        config_from_dict({"feedback": {"asynchronous": True, "credit": "spread"}})


def test_an_asynchronous_verdict_on_an_ended_episode_is_credited_but_moves_no_anchor_of_the_next():
    src = Gated([1, -1])
    loop = FeedbackLoop(
        LIFT, source=src, scheduler=EveryK(1, k=1), describe=describe_transition, num_envs=1, weight=0.5,
        asynchronous=True,
    )  # fmt: skip
    loop.start([scene(1.0)])

    def step(t, z, reset=None):
        loop.process(t, np.zeros((1, 4)), np.zeros(1), [scene(z, t + 1)], np.array([reset is not None]), [reset])

    step(0, 0.95)  # asked about 1.0 -> 0.95; the teacher thinks
    step(1, 0.9, reset=scene(1.2))  # the episode ends meanwhile; the next one starts at 1.2
    src.release.set()
    assert loop.pop_credits() == [(0, 0, 0, 0.5)]  # its +1 still pays the step it judged
    step(2, 1.15)
    loop.pop_credits()
    # the next episode's question starts from its own first scene, not from the old episode's 0.95
    assert src.seen[1].transition.before.position("gripper")[2] == 1.2
