"""The feedback model (``feedback.model``): it learns a known rule, spends exactly its budget where it
is unsure, answers the other queries through the loop, and its bad inputs get one clear line."""

import numpy as np
import pytest

from lafite_core import FeedbackSource, SceneState, Transition, Verdict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.ask_options import AskOptions
from lafite_core.feedback.asking import ModelAsker, make_asker
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import FeedbackLoop
from lafite_core.feedback.model import BUILTIN, FeedbackModel, transition_features
from lafite_core.feedback.rules import decide, measure
from lafite_core.feedback.schedulers import EveryK

LIFT = BUILTIN_TASKS["lift"]
CUBE = (0.0, 0.0, 0.83)


def scene(g, step=0):
    return SceneState(
        objects={"gripper": tuple(g), "cube": CUBE, "goal": (0.0, 0.0, 0.9)}, gripper_opening=0.08, step=step
    )


def approach_motions(n, seed):
    """Random gripper motions far from the cube, labelled by the rule oracle's rules (2 cm)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        start = np.array(CUBE) + rng.uniform([-0.2, -0.2, 0.06], [0.2, 0.2, 0.3])
        end = start + rng.uniform(-0.05, 0.05, 3)
        tr = Transition(scene(start), scene(end, step=4))
        out.append((tr, decide(LIFT, measure(LIFT, tr))[0]))
    return out


def test_the_ensemble_learns_the_approach_rule_from_synthetic_motions():
    train, test = approach_motions(600, 0), approach_motions(400, 1)
    model = BUILTIN["ensemble"](LIFT, {"steps": 400, "lr": 3e-3})
    x = np.asarray([transition_features(LIFT, tr) for tr, _ in train], dtype=np.float32)
    model.fit(x, np.asarray([s + 1 for _, s in train]))
    xt = np.asarray([transition_features(LIFT, tr) for tr, _ in test], dtype=np.float32)
    predicted = model.predict(xt).mean(axis=0).argmax(axis=1) - 1
    truth = np.asarray([s for _, s in test])
    assert {-1, 0, 1} <= set(truth.tolist())
    per_class = [float(np.mean(predicted[truth == c] == c)) for c in (-1, 0, 1)]
    assert np.mean(predicted == truth) >= 0.9 and min(per_class) >= 0.75, per_class


class Members(FeedbackModel):
    """Two members that agree except on the envs listed in ``disputed`` (by the gripper's x)."""

    name = "members"

    def __init__(self, disputed):
        self.disputed = set(disputed)
        self.fits = 0

    def fit(self, x, y):
        self.fits += 1

    def predict(self, x):
        a = np.tile([0.1, 0.1, 0.8], (len(x), 1))
        b = a.copy()
        b[np.isin(np.rint(x[:, 0]).astype(int), list(self.disputed))] = [0.8, 0.1, 0.1]
        return np.stack([a, b])


class Recorder(FeedbackSource):
    name = "recorder"

    def __init__(self):
        self.seen = []

    def judge(self, queries):
        self.seen.extend(queries)
        return [Verdict(1, text="good", source=self.name) for _ in queries]


def features_by_env(task, tr):
    return [tr.after.position("gripper")[0] * 10, *transition_features(task, tr)]


def run_loop(asker, source, steps=60, envs=4):
    """Envs whose gripper sits at x = env / 10 and creeps down; every_k k = 2."""
    loop = FeedbackLoop(
        LIFT, source=source, scheduler=EveryK(envs, k=2), describe=describe_transition, num_envs=envs,
        total_steps=steps, model=asker,
    )  # fmt: skip
    zs = lambda t: [scene((e / 10, 0.0, 1.0 - 0.005 * t), step=t) for e in range(envs)]  # noqa: E731
    loop.start(zs(0))
    out = []
    for t in range(steps):
        r = loop.process(t, np.zeros((envs, 4)), np.zeros(envs), zs(t + 1), np.zeros(envs, bool), [None] * envs)
        out.append(r)
    return loop, np.asarray(out)


def test_disagreement_spends_exactly_the_budget_on_the_disputed_env_and_the_model_answers_the_rest():
    from dataclasses import replace

    task = replace(LIFT, features=features_by_env)
    asker = ModelAsker(task, Members(disputed={2}), AskOptions(budget=12, warmup=0, retrain_every=1), seed=0)
    src = Recorder()
    loop, rewards = run_loop(asker, src)
    assert len(src.seen) == 12 and asker.spent == 12
    assert {q.env_index for q in src.seen} == {2}  # the only env the members disagree on
    row = asker.metrics()
    assert row["model_answers"] == 12 and row["model_verdicts"] == 30 * 4 - 12
    assert row["model_good"] > 0  # the model said "good" (its members agree on 0.8) where not asked
    # env 2: +1 only where the teacher answered (the members' mean is under `confidence` there);
    # the other envs: +1 from the model after its first answer
    assert (rewards[:, 2] > 0).sum() == 12
    assert (rewards[:, [0, 1, 3]] > 0).sum() == 30 * 3 - 3 * 3  # not in the 3 rounds up to its first answer


def test_random_choice_under_the_same_budget_is_the_control_arm():
    from dataclasses import replace

    task = replace(LIFT, features=features_by_env)
    asker = ModelAsker(task, Members(disputed={2}), AskOptions(budget=12, choose="random", warmup=0), seed=0)
    src = Recorder()
    run_loop(asker, src)
    assert len(src.seen) == 12 and len({q.env_index for q in src.seen}) > 1


def test_a_random_share_mixes_random_questions_into_the_disagreement_choice():
    from dataclasses import replace

    task = replace(LIFT, features=features_by_env)
    seen = {}
    for share in (0.0, 0.5, 1.0):
        asker = ModelAsker(task, Members(disputed={2}), AskOptions(budget=30, warmup=0, random_share=share), seed=0)
        src = Recorder()
        drawn = dict(asker.rng.bit_generator.state)
        run_loop(asker, src)
        if share == 0.0:  # no draw at all: a run without the option is the run it was before
            assert asker.rng.bit_generator.state == drawn
        seen[share] = [q.env_index for q in src.seen]
        assert asker.spent == len(src.seen) == 30  # the budget, spent exactly either way
    assert set(seen[0.0]) == {2}  # disagreement alone: only the disputed env
    others = [sum(e != 2 for e in seen[s]) for s in (0.5, 1.0)]
    assert 0 < others[0] < others[1]  # half its questions at random: some elsewhere, fewer than all random


def test_balance_phase_asks_about_the_phase_with_the_fewest_answers_first():
    asker = make_asker(LIFT, {"budget": 6, "warmup": 0, "balance": "phase", "steps": 5}, BUILTIN, seed=0)
    for _ in range(3):
        asker.asked(np.zeros(59, dtype=np.float32), Verdict(1), "approach")
    asker.asked(np.zeros(59, dtype=np.float32), Verdict(0, error="timeout"), "grasp")  # no answer: not counted
    unsure = np.array([0.9, 0.1, 0.5, 0.8])
    phases = ["approach", "grasp", "approach", "lift"]
    # grasp and lift have no answers: they go first (the more unsure first), then approach
    assert asker.choose(1.0, unsure, phases) == [3, 1]
    assert asker.phases == {"approach": 3}
    plain = make_asker(LIFT, {"budget": 6, "warmup": 0, "steps": 5}, BUILTIN, seed=0)
    plain.spent = 4
    assert plain.choose(1.0, unsure, phases) == [0, 3]  # without balance: the most unsure
    restored = make_asker(LIFT, {"budget": 6, "warmup": 0, "balance": "phase", "steps": 5}, BUILTIN, seed=0)
    restored.load_state_dict(asker.state_dict())
    assert restored.phases == {"approach": 3}


def test_before_warmup_the_model_says_neutral_and_failed_answers_do_not_train_it():
    class Failing(FeedbackSource):
        name = "failing"

        def judge(self, queries):
            return [Verdict(0, source=self.name, error="TimeoutError: slow") for _ in queries]

    asker = make_asker(LIFT, {"budget": 8, "warmup": 4}, BUILTIN, seed=0)
    loop, rewards = run_loop(asker, Failing())
    assert asker.spent == 8 and asker.y == [] and asker.fitted_at == 0
    assert not rewards.any() and loop.errors_total == 8
    assert asker.metrics()["model_neutral"] == 1.0


def test_resume_state_round_trips_and_a_corrupted_one_is_one_line():
    train = approach_motions(80, 2)
    a = make_asker(LIFT, {"budget": 10, "steps": 20}, BUILTIN, seed=5)
    for tr, s in train:
        a.asked(np.asarray(transition_features(LIFT, tr), dtype=np.float32), Verdict(s))
    a.end_round()
    b = make_asker(LIFT, {"budget": 10, "steps": 20}, BUILTIN, seed=5)
    b.load_state_dict(a.state_dict())
    x = np.asarray([transition_features(LIFT, tr) for tr, _ in approach_motions(20, 3)], dtype=np.float32)
    assert np.array_equal(a.model.predict(x), b.model.predict(x)) and b.spent == a.spent == 80
    for asker in (a, b):  # the same next fit from the same generator state: the same model
        for tr, s in approach_motions(40, 4):
            asker.asked(np.asarray(transition_features(LIFT, tr), dtype=np.float32), Verdict(s))
        asker.end_round()
    assert a.fitted_at == b.fitted_at == 120 and np.array_equal(a.model.predict(x), b.model.predict(x))
    broken = a.state_dict()
    broken["model"]["params"] = broken["model"]["params"][:2]
    with pytest.raises(ValueError, match="feedback model's state does not load .*untouched"):
        b.load_state_dict(broken)


def test_bad_model_options_name_the_key(tmp_path):
    with pytest.raises(ValueError, match=r"unknown feedback model 'forest'; valid models are \['ensemble'\]"):
        make_asker(LIFT, {"budget": 10, "name": "forest"}, BUILTIN, seed=0)
    with pytest.raises(ValueError, match=r"feedback.model: unknown option 'member'"):
        make_asker(LIFT, {"budget": 10, "member": 3}, BUILTIN, seed=0)
    with pytest.raises(ValueError, match=r"feedback.model.budget: required"):
        make_asker(LIFT, {"warmup": 3}, BUILTIN, seed=0)
    with pytest.raises(ValueError, match=r"init_from: .*not found; give a feedback.jsonl or its run directory"):
        make_asker(LIFT, {"budget": 10, "init_from": str(tmp_path / "nope")}, BUILTIN, seed=0)
    # a task's own features that cannot be computed are found before training, not mid-run
    from dataclasses import replace

    broken = replace(LIFT, features=lambda task, tr: [tr.before.position("handle")[0]])
    with pytest.raises(ValueError, match=r"task lift fail on a made-up motion .*KeyError: .unknown object 'handle'"):
        make_asker(broken, {"budget": 10}, BUILTIN, seed=0)
    huge = replace(LIFT, features=lambda task, tr: [1.0, 1e39])
    said = r"features of task lift on a made-up motion are \[ 1. inf\] \(shape \(2,\), as float32\); expected a flat"
    with pytest.raises(ValueError, match=said):
        make_asker(huge, {"budget": 10}, BUILTIN, seed=0)
    # a measure a real scene reports and a made-up one lacks (Stack's clearance_z) is no reason to refuse
    stack = BUILTIN_TASKS["stack"]
    reads = replace(
        stack, features=lambda task, tr: [tr.after.measures["clearance_z"] - tr.before.position("cubeA")[2]]
    )
    assert make_asker(reads, {"budget": 10}, BUILTIN, seed=0) is not None


def test_with_advice_on_the_model_learns_the_teachers_advice_and_gives_it_where_it_answers(tmp_path):
    """Taught the oracle's approach advice (toward the cube, fingers open) on 400 answers, the
    model's advice on new motions has the oracle's sign on most axes; it is kept in resume.pt, and
    ``init_from`` the same recorded answers gives the same model."""
    import json

    from lafite_core.feedback.advice import advise

    opts = {"budget": 1000, "warmup": 10, "steps": 300}
    asker = make_asker(LIFT, opts, BUILTIN, seed=0, advice=True)
    assert make_asker(LIFT, opts, BUILTIN, seed=0).advice is None  # advice off: nothing more to learn
    records = []
    for tr, s in approach_motions(400, 0):
        advice = advise(LIFT, tr.after)
        asker.asked(np.asarray(transition_features(LIFT, tr), dtype=np.float32), Verdict(s, advice=advice))
        records.append({"before": tr.before.to_dict(), "after": tr.after.to_dict(), "score": s, "advice": advice})
    asker.end_round()
    (tmp_path / "feedback.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    reused = make_asker(LIFT, {**opts, "init_from": str(tmp_path)}, BUILTIN, seed=0, advice=True)
    assert reused.n_reused == 400 and reused.advice.fitted_at == 400
    test = approach_motions(200, 1)
    x = np.asarray([transition_features(LIFT, tr) for tr, _ in test], dtype=np.float32)
    given = asker.answered([0] * len(test), by_teacher={0}, x=x)
    assert 0 not in given and len(given) == len(test) - 1  # the teacher's own answer keeps its advice
    truth = np.asarray([advise(LIFT, tr.after) for tr, _ in test[1:]])
    got = np.asarray([g if g is not None else (0, 0, 0, 0) for g in given.values()])
    assert (got[:, 3] == -1).all()  # fingers open while approaching: every answer said so
    assert np.mean(got[:, :3] == truth[:, :3]) >= 0.85
    restored = make_asker(LIFT, opts, BUILTIN, seed=0, advice=True)
    restored.load_state_dict(asker.state_dict())
    assert restored.answered([0] * len(test), set(), x) == asker.answered([0] * len(test), set(), x)
    assert reused.answered([0] * len(test), set(), x) == asker.answered([0] * len(test), set(), x)
    asker.asked(x[0], Verdict(1))  # an answer without advice (e.g. a solved task) teaches 0 on every axis
    assert asker.advice.y[-1] == [1, 1, 1, 1]  # the index of 0 in CLASSES (-1, 0, +1)


def test_model_answered_queries_carry_the_models_advice_through_the_loop():
    class Advising(Recorder):
        def judge(self, queries):
            self.seen.extend(queries)
            return [Verdict(1, text="good", source=self.name, advice=(1, 0, 0, 0)) for _ in queries]

    class Majority(FeedbackModel):
        """Predicts, sure, the class most of its answers had (one member; neutral before any)."""

        top = 1

        def fit(self, x, y):
            self.top = int(np.bincount(y, minlength=3).argmax())

        def predict(self, x):
            return np.tile(np.eye(3)[self.top] * 0.9 + 0.1 / 3, (1, len(x), 1))

    def paid(learns_advice):
        """Per step and env, the advice term of an action along +x (1: it followed some advice)."""
        models = {"majority": lambda task, options, seed: Majority()}
        spec = {"budget": 12, "warmup": 4, "retrain_every": 4, "name": "majority"}
        asker = make_asker(LIFT, spec, models, 0, advice=learns_advice)
        envs, steps = 4, 40
        loop = FeedbackLoop(
            LIFT, source=Advising(), scheduler=EveryK(envs, k=2), describe=describe_transition, num_envs=envs,
            total_steps=steps, model=asker, advice="reward", advice_weight=1.0,
        )  # fmt: skip
        zs = lambda t: [scene((e / 10, 0.0, 1.0 - 0.005 * t), step=t) for e in range(envs)]  # noqa: E731
        loop.start(zs(0))
        out = []
        for t in range(steps):
            act = np.tile([1.0, 0.0, 0.0, 0.0], (envs, 1))
            loop.process(t, act, np.zeros(envs), zs(t + 1), np.zeros(envs, bool), [None] * envs)
            out.append(loop.last_advice.copy())
        assert asker.spent == 12
        return np.asarray(out)

    learned, teacher_only = paid(True), paid(False)
    assert (learned[-20:] == 1.0).all()  # every query answered carries advice, the model's included
    assert teacher_only[-20:].mean() < 0.5  # without learning it, only the teacher's 12 answers advise
    assert (learned >= teacher_only).all()


def test_an_llm_teacher_over_http_trains_the_model_and_gets_only_its_budget(tmp_path):
    """Every teacher trains the model through the same loop: here llm_openai, over loopback HTTP."""
    import gymnasium as gym
    from openai_server import FakeOpenAI

    from lafite_core import FeedbackWrapper
    from lafite_core.feedback.jsonl import read_jsonl

    server = FakeOpenAI(default=("reply", "good move"), models=["judge"])
    try:
        env = FeedbackWrapper(
            gym.make("lafite/PandaLift-v0", horizon=8), source="llm_openai", total_steps=48, out=tmp_path,
            options={"base_url": server.base_url, "model": "judge", "tools": "none"},
            model={"budget": 3, "warmup": 1, "retrain_every": 1},
        )  # fmt: skip
        env.reset(seed=0)
        infos = [env.step(np.array([0.0, 0.0, -1.0, 1.0], dtype=np.float32))[-1]["lafite"] for _ in range(48)]
        checked = len(server.requests) - len(read_jsonl(tmp_path / "feedback.jsonl"))  # the probe before training
        asker = env.teacher.loop.model
        env.close()
    finally:
        server.close()
    rows = read_jsonl(tmp_path / "feedback.jsonl")
    assert len(rows) == asker.spent == len(asker.y) == 3 and checked == 1  # the teacher's answers only
    assert all(r["source"] == "llm_openai" and r["score"] == 1 for r in rows)
    assert asker.fitted_at == 3 and sum(i["queried"] for i in infos) > 3  # the model answered the other queries
