"""Query schedules on synthetic step streams, teacher noise statistics, weight schedules, spread credit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import lafite, sets

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.loop import FeedbackLoop, WeightSchedule
from lafite_core.feedback.schedulers import BUILTIN, ScheduleContext
from lafite_core.values import Query, SceneState, Transition, Verdict
from lafite_rule_oracle.noise import Noise
from lafite_rule_oracle.oracle import RuleOracle, Thresholds, assess

LIFT = BUILTIN_TASKS["lift"]


def scene(gripper_z: float, step: int = 0, grasped: bool = False, cube_z: float = 0.83) -> SceneState:
    return SceneState(
        objects={"gripper": (0.0, 0.0, gripper_z), "cube": (0.0, 0.0, cube_z), "goal": (0.0, 0.0, 0.9)},
        grasped=grasped,
        step=step,
    )


def stream(num_envs: int, steps: int, horizon: int = 50, seed: int = 0):
    """Synthetic contexts: envs in different episode phases, random policy statistics, episodes of ``horizon``."""
    rng = np.random.default_rng(seed)
    ep = np.zeros(num_envs, dtype=np.int64)
    offsets = rng.integers(0, horizon, num_envs)
    for t in range(steps):
        ep += 1
        done = ((ep + offsets) % horizon) == 0
        scenes = [scene(max(0.83, 1.0 - 0.008 * e), int(e), grasped=e > 30) for e in ep]
        yield ScheduleContext(
            step=t,
            episode_steps=ep.copy(),
            scenes=scenes,
            done=done,
            phases=[LIFT.phase(s) for s in scenes],
            total_steps=steps,
            policy={"value": rng.normal(size=num_envs), "log_prob": rng.normal(size=num_envs)},
        )
        ep[done] = 0


def run(name: str, options: dict, num_envs: int = 8, steps: int = 2000) -> list[np.ndarray]:
    sched = BUILTIN[name](num_envs, options)
    out = []
    for ctx in stream(num_envs, steps):
        mask, reasons = sched.select(ctx)
        assert mask.shape == (num_envs,) and len(reasons) == num_envs
        out.append(np.asarray(mask, dtype=bool))
    return out


def test_every_k_asks_every_k_steps_and_at_episode_end():
    sched = BUILTIN["every_k"](3, {"k": 4})
    for ctx in stream(3, 200):
        mask, reasons = sched.select(ctx)
        expected = (ctx.episode_steps % 4 == 0) | ctx.done
        assert mask.tolist() == expected.tolist()
        assert [r for r, m in zip(reasons, mask) if m] == [
            "every_k" if e % 4 == 0 else "episode_end" for e, m in zip(ctx.episode_steps, mask) if m
        ]


@pytest.mark.parametrize("profile", ["constant", "decreasing", "increasing"])
def test_budget_is_spent_exactly_and_on_its_profile(profile):
    masks = run("budget", {"budget": 600, "profile": profile}, num_envs=8, steps=2000)
    per_step = np.array([m.sum() for m in masks])
    assert per_step.sum() == 600
    first, second = per_step[:1000].sum(), per_step[1000:].sum()
    expected_first = {"constant": 300, "decreasing": 450, "increasing": 150}[profile]
    assert abs(first - expected_first) <= 2, (first, second)


def test_budget_spreads_over_envs_and_respects_min_gap():
    masks = run("budget", {"budget": 4000, "min_gap": 3}, num_envs=8, steps=2000)
    m = np.stack(masks)
    per_env = m.sum(axis=0)
    assert per_env.max() - per_env.min() <= per_env.mean() * 0.2
    for e in range(8):
        asked = np.flatnonzero(m[:, e])
        assert (np.diff(asked) >= 3).all() or (np.diff(asked) >= 1).all()  # gaps reset at episode ends
    assert m.sum() <= 4000


def test_budget_needs_the_run_length():
    sched = BUILTIN["budget"](2, {"budget": 10})
    ctx = ScheduleContext(step=0, episode_steps=np.ones(2, int), scenes=[], done=np.zeros(2, bool))
    with pytest.raises(ValueError, match="needs the run's planned length"):
        sched.select(ctx)


def test_budget_spends_nothing_on_an_env_the_loop_cannot_ask():
    """A crashed env's (or one whose question is in flight): the budget goes to another env."""
    from lafite_core.feedback.describe import describe_transition

    src = RuleOracle(LIFT)
    sched = BUILTIN["budget"](2, {"budget": 100})
    loop = FeedbackLoop(LIFT, source=src, scheduler=sched, describe=describe_transition, num_envs=2, total_steps=2)
    loop.start([scene(1.0), scene(1.0)])
    acts, zero = np.zeros((2, 4)), np.zeros(2)
    loop.process(0, acts, zero, [scene(0.98, 1)] * 2, np.zeros(2, bool), [None] * 2, crashed=np.array([True, False]))
    assert loop.last_queried == [1] and sched.used == 1  # env 0 crashed: not asked, not counted


def test_phase_change_asks_at_phase_changes_and_every_k():
    sched = BUILTIN["phase_change"](1, {"k": 10})
    asked, reasons = [], []
    for ctx in stream(1, 60, horizon=1000):
        m, r = sched.select(ctx)
        if m[0]:
            asked.append(int(ctx.episode_steps[0]))
            reasons.append(r[0])
    # approach -> grasp near the cube, grasp -> lift when grasped at step 31
    changes = [r for r in reasons if r.startswith("phase")]
    assert changes == ["phase approach -> grasp", "phase grasp -> lift"]
    assert all(b - a <= 10 for a, b in zip(asked, asked[1:]))
    only_changes = run("phase_change", {}, num_envs=1, steps=49)
    assert sum(int(m[0]) for m in only_changes) <= 2


def test_uncertainty_asks_the_most_uncertain_at_the_rate():
    num_envs, steps, rate = 8, 3000, 1 / 16
    sched = BUILTIN["uncertainty"](num_envs, {"rate": rate, "signal": "surprise"})
    asked_scores, all_scores, n = [], [], 0
    for ctx in stream(num_envs, steps):
        m, _ = sched.select(ctx)
        score = -ctx.policy["log_prob"]
        asked_scores.extend(score[m])
        all_scores.extend(score)
        n += int(m.sum())
    assert n <= rate * num_envs * steps + num_envs
    assert n >= 0.8 * rate * num_envs * steps
    # asked env-steps are the surprising ones: above the 1 - rate quantile of all
    assert np.median(asked_scores) > np.quantile(all_scores, 1 - 2 * rate)


def drifting(num_envs: int, steps: int, horizon: int = 100, decay: float = 5.0, seed: int = 0):
    """Contexts whose value estimates get calmer over the run (their step-to-step change shrinks
    ``decay``-fold, as an untrained critic's does on Lift) in episodes that all start together."""
    rng = np.random.default_rng(seed)
    value = np.zeros(num_envs)
    for t in range(steps):
        ep = np.full(num_envs, t % horizon + 1)
        value = value + rng.normal(size=num_envs) * decay ** (-t / steps)
        yield ScheduleContext(
            step=t,
            episode_steps=ep,
            scenes=[],
            done=ep == horizon,
            total_steps=steps,
            policy={"value": value.copy(), "log_prob": -np.abs(value)},
        )


@pytest.mark.parametrize("signal", ["value_change", "surprise"])
@pytest.mark.parametrize("decay", [1.0, 5.0, 0.2])
def test_uncertainty_honours_its_rate_when_the_scores_drift(signal, decay):
    """Steady, shrinking (the Lift critic early on) or growing scores: the run asks its rate, never more."""
    num_envs, steps, rate = 16, 4000, 0.0725
    sched = BUILTIN["uncertainty"](num_envs, {"rate": rate, "signal": signal})
    asked = sum(int(sched.select(ctx)[0].sum()) for ctx in drifting(num_envs, steps, decay=decay))
    cap = rate * num_envs * steps
    assert 0.97 * cap <= asked <= cap, (asked, cap)


def test_uncertainty_asks_the_most_uncertain_envs_of_a_step_first():
    sched = BUILTIN["uncertainty"](4, {"rate": 0.25, "window": 16})
    sched.window.extend([0.0] * 16)  # every positive score is a candidate
    sched.prev_value = np.zeros(4)
    ctx = ScheduleContext(
        step=0,
        episode_steps=np.full(4, 5),
        scenes=[],
        done=np.zeros(4, bool),
        policy={"value": np.array([0.1, -3.0, 0.5, 2.0])},
    )
    mask, reasons = sched.select(ctx)
    assert mask.tolist() == [False, True, False, False]  # one token: the largest |V(s_t) - V(s_t-1)|
    assert reasons[1] == "value_change 3 > 0"
    # the same step with env 1 unaskable (a crashed worker, a question in flight): the token goes to
    # the most uncertain env that can be asked, not to env 1 (where the loop would drop it)
    sched = BUILTIN["uncertainty"](4, {"rate": 0.25, "window": 16})
    sched.window.extend([0.0] * 16)
    sched.prev_value = np.zeros(4)
    ctx = dataclasses.replace(ctx, available=np.array([True, False, True, True]))
    assert sched.select(ctx)[0].tolist() == [False, False, False, True] and sched.tokens == 0


def test_uncertainty_keeps_episode_starts_out_of_its_window():
    sched = BUILTIN["uncertainty"](3, {"rate": 0.5})
    for ctx in stream(3, 200):
        sched.select(ctx)
    scored = sum(int((c.episode_steps > 1).sum()) for c in stream(3, 200))
    assert len(sched.window) == scored < 600


def test_uncertainty_max_gap_asks_every_env_at_least_that_often():
    num_envs, steps, rate, gap = 8, 3000, 0.08, 16
    sched = BUILTIN["uncertainty"](num_envs, {"rate": rate, "max_gap": gap})
    since = np.zeros(num_envs, dtype=int)
    waits, overdue = [], 0
    for ctx in stream(num_envs, steps):
        since += 1
        mask, reasons = sched.select(ctx)
        waits += since[mask].tolist()
        overdue += sum(r.endswith("steps since asked") for r, m in zip(reasons, mask) if m)
        since[mask | ctx.done] = 0
    n = len(waits)
    assert 0.97 * rate * num_envs * steps <= n <= rate * num_envs * steps
    # overdue envs share the tokens: a few wait a step or three longer, nobody much longer
    assert np.mean(np.array(waits) <= gap) > 0.95 and max(waits) <= gap + 4
    assert 0 < overdue < n  # some queries are overdue ones, the rest the most uncertain


def test_uncertainty_state_round_trips():
    a = BUILTIN["uncertainty"](4, {"rate": 0.1})
    contexts = list(stream(4, 300))
    for ctx in contexts[:150]:
        a.select(ctx)
    b = BUILTIN["uncertainty"](4, {"rate": 0.1})
    b.load_state_dict(a.state_dict())
    b.prev_value = a.prev_value
    b.gaps.since = a.gaps.since.copy()
    for ctx in contexts[150:]:
        assert a.select(ctx)[0].tolist() == b.select(ctx)[0].tolist()


def test_uncertainty_value_change_needs_policy_values():
    sched = BUILTIN["uncertainty"](2, {})
    ctx = ScheduleContext(step=0, episode_steps=np.ones(2, int), scenes=[], done=np.zeros(2, bool))
    with pytest.raises(ValueError, match="needs the policy's value estimates"):
        sched.select(ctx)


def test_warmup_then_stop_stops():
    masks = run("warmup_then_stop", {"k": 4, "stop_after": 4000}, num_envs=8, steps=1000)
    counts = np.array([m.sum() for m in masks])
    assert counts[:500].sum() > 0 and counts[500:].sum() == 0


@pytest.mark.parametrize(
    "name,options,message",
    [
        ("budget", {}, "feedback.schedule: budget missing required option 'budget'"),
        ("budget", {"budget": -1}, "feedback.schedule.budget must be an integer >= 0; received -1"),
        ("budget", {"budget": 5, "profile": "bursty"}, "feedback.schedule.profile must be one of ['constant'"),
        ("uncertainty", {"rate": 2}, "feedback.schedule.rate must be a number in (0, 1]"),
        ("uncertainty", {"signal": "vibes"}, "feedback.schedule.signal must be one of ['value_change', 'surprise']"),
        ("uncertainty", {"max_gap": 0}, "feedback.schedule.max_gap must be an integer >= 1; received 0"),
        ("phase_change", {"k": 0}, "feedback.schedule.k must be an integer >= 1; received 0"),
        ("warmup_then_stop", {"stop_after": "soon"}, "feedback.schedule.stop_after must be an integer >= 0"),
        ("warmup_then_stop", {"stop": 5}, "unknown option(s) ['stop'] for warmup_then_stop"),
    ],
)
def test_scheduler_options_are_validated(name, options, message):
    with pytest.raises(ValueError) as exc:
        BUILTIN[name](4, options)
    assert message in str(exc.value)


class Answers:
    """A teacher that answers ``score`` always and records which envs it was asked about."""

    name = "answers"

    def __init__(self, score: int) -> None:
        self.score = score

    def judge(self, queries):
        return [Verdict(self.score) for _ in queries]


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_schedulers_never_see_the_answer(name):
    """The same step stream gives the same decisions whatever the teacher says."""
    options = {"budget": {"budget": 300}, "warmup_then_stop": {"stop_after": 3000}}.get(name, {})
    decisions = []
    for score in (1, -1):
        sched = BUILTIN[name](8, dict(options))
        loop = FeedbackLoop(LIFT, source=Answers(score), scheduler=sched, describe=lambda t, tr: "", num_envs=8)
        loop.total_steps = 600
        asked = []
        for ctx in stream(8, 600):
            loop.start(ctx.scenes) if ctx.step == 0 else None
            before = loop.stats.queries
            rewards = loop.process(
                ctx.step, np.zeros((8, 4)), np.zeros(8), ctx.scenes, ctx.done, ctx.scenes, policy=ctx.policy
            )
            asked.append(np.flatnonzero(rewards != 0).tolist())
            assert loop.stats.queries - before == len(asked[-1])
        decisions.append(asked)
    assert decisions[0] == decisions[1]
    assert sum(map(len, decisions[0])) > 0


# ------------------------------------------------------------------------------ noise models


def query(before: SceneState, after: SceneState, env: int = 0, previous: SceneState | None = None) -> Query:
    return Query(env, after.step, "lift", Transition(before, after, (), previous), "")


CLOSER = query(scene(1.0), scene(0.98, 4))  # +1, progress 0.02


def draws(noise: Noise, q: Query = CLOSER, n: int = 10_000) -> list[int]:
    score, reason, progress = assess(LIFT, q.transition)
    return [noise.apply(None, score, reason, progress)[0] for _ in range(n)]


@pytest.mark.parametrize("eps", [0.1, 0.2, 0.3])
def test_mistake_flips_eps_of_the_verdicts(eps):
    scores = draws(Noise(mistake=eps, seed=1))
    assert abs(scores.count(-1) / len(scores) - eps) < 0.02
    assert scores.count(0) == 0


def test_skip_abstains_with_probability_and_below_progress():
    scores = draws(Noise(skip=0.3, seed=2))
    assert abs(scores.count(0) / len(scores) - 0.3) < 0.02
    assert set(draws(Noise(skip_below=0.05), n=10)) == {0}  # 2 cm of progress is too small to judge
    assert set(draws(Noise(skip_below=0.01), n=10)) == {1}


def test_equal_is_neutral_under_the_threshold_but_never_for_events():
    assert set(draws(Noise(equal=0.05), n=10)) == {0}
    assert set(draws(Noise(equal=0.01), n=10)) == {1}
    grasp = query(scene(0.84), scene(0.84, 4, grasped=True))
    assert set(draws(Noise(equal=0.5), grasp, n=10)) == {1}


@pytest.mark.parametrize("beta", [20.0, 50.0, 100.0])
def test_stochastic_samples_good_with_sigmoid_of_progress(beta):
    scores = draws(Noise(stochastic=beta, seed=3))
    expected = 1 / (1 + np.exp(-beta * 0.02))
    assert abs(scores.count(1) / len(scores) - expected) < 0.02
    farther = query(scene(0.98), scene(1.0, 4))
    scores = draws(Noise(stochastic=beta, seed=3), farther)
    assert abs(scores.count(1) / len(scores) - (1 - expected)) < 0.02


def test_noise_is_seeded_and_resumable():
    a, b = Noise(mistake=0.3, seed=7), Noise(mistake=0.3, seed=7)
    assert draws(a, n=500) == draws(b, n=500)
    state = a.state_dict()
    c = Noise(mistake=0.3, seed=99)
    c.load_state_dict(state)
    assert draws(a, n=500) == draws(c, n=500)
    assert draws(Noise(mistake=0.3, seed=7), n=500) != draws(Noise(mistake=0.3, seed=8), n=500)


def test_myopic_judges_only_the_latest_step():
    # since the reference the gripper came 4 cm closer, but its latest step went 1 cm back (5 mm counts)
    q = query(scene(1.0), scene(0.96, 8), previous=scene(0.95, 7))
    fine = Thresholds(move=0.005)
    full = RuleOracle(LIFT, fine).judge([q])[0]
    myopic = RuleOracle(LIFT, fine, noise=Noise(myopic=True)).judge([q])[0]
    assert full.score == 1 and myopic.score == -1


def test_delay_delivers_each_verdict_d_steps_late():
    oracle = RuleOracle.from_options(LIFT, {"delay": 8})
    # one env queried every 4 steps, alternately closer and farther
    zs = [1.0, 0.98, 1.0, 0.98, 1.0, 0.98, 1.0]
    got, truth = [], []
    for k in range(1, len(zs)):
        q = query(scene(zs[k - 1], 4 * (k - 1)), scene(zs[k], 4 * k))
        truth.append(assess(LIFT, q.transition)[0])
        v = oracle.judge([q])[0]
        got.append((v.score, v.info))
    assert got[:2] == [(0, {"pending": 1})] * 2
    # the query at episode step 4k gets the verdict of episode step 4k - 8
    assert [g[0] for g in got[2:]] == truth[:-2]
    assert all(g[1] == {"delayed": 1} for g in got[2:])
    # a new episode: pending verdicts are dropped, also when its first question is about a later
    # episode step than the last one asked (few questions: a budget, a feedback model)
    for run_step, episode_step in ((40, 4), (160, 30)):
        tr = Transition(scene(1.0, episode_step - 4), scene(0.98, episode_step))
        v = oracle.judge([Query(0, run_step, "lift", tr, "")])[0]
        assert v.score == 0 and v.info == {"pending": 1}


def test_noise_models_combine_and_are_logged():
    noisy = RuleOracle.from_options(LIFT, {"mistake": 0.5, "skip": 0.5, "seed": 4})
    verdicts = noisy.judge([CLOSER] * 2000)
    skipped = [v for v in verdicts if v.info.get("skipped")]
    flipped = [v for v in verdicts if v.info.get("flipped")]
    assert abs(len(skipped) / 2000 - 0.5) < 0.04
    assert abs(len(flipped) / (2000 - len(skipped)) - 0.5) < 0.04
    assert all(v.score == 0 and "skipped by noise" in v.text for v in skipped)
    assert all(v.score == -1 and "flipped by noise" in v.text for v in flipped)


@pytest.mark.parametrize(
    "options,message",
    [
        ({"skip": 1.5}, "feedback.options.skip must be in [0, 1]; received 1.5"),
        ({"delay": -2}, "feedback.options.delay must be >= 0; received -2"),
        ({"myopic": "yes"}, "feedback.options.myopic: expected bool, received 'yes'"),
        ({"stochastic": -1.0}, "feedback.options.stochastic must be >= 0; received -1.0"),
    ],
)
def test_noise_options_are_validated(options, message):
    with pytest.raises(ValueError) as exc:
        RuleOracle.from_options(LIFT, options)
    assert message in str(exc.value)


# -------------------------------------------------------------- reward combination


def test_weight_schedule_anneals_the_teacher_weight():
    loop = FeedbackLoop(
        LIFT,
        source=Answers(1),
        scheduler=BUILTIN["every_k"](1, {"k": 1}),
        weight=2.0,
        describe=lambda t, tr: "",
        num_envs=1,
        weight_schedule=WeightSchedule.from_dict({"final": 0.0, "start": 0.5, "end": 1.0}),
    )
    loop.total_steps = 100
    loop.start([scene(1.0)])
    got = [
        float(loop.process(t, np.zeros((1, 4)), np.zeros(1), [scene(1.0, t + 1)], np.zeros(1, bool), [None])[0])
        for t in range(100)
    ]
    assert got[0] == 2.0 and got[50] == 2.0 and got[75] == pytest.approx(1.0) and got[99] == pytest.approx(0.04)
    cos = WeightSchedule.from_dict({"final": 0.0, "shape": "cosine"})
    assert cos.factor(0.5) == pytest.approx(0.5) and cos.factor(0.25) == pytest.approx(0.8535, abs=1e-3)
    with pytest.raises(ValueError, match="feedback.weight_schedule.start: must be a number in"):
        WeightSchedule.from_dict({"start": 2})


def test_spread_credit_divides_a_verdict_over_the_steps_since_the_last_query():
    from lafite_core.training.ppo import apply_credits

    loop = FeedbackLoop(
        LIFT,
        source=Answers(1),
        scheduler=BUILTIN["every_k"](2, {"k": 4}),
        describe=lambda t, tr: "",
        num_envs=2,
        credit="spread",
    )
    loop.start([scene(1.0), scene(1.0)])
    shaped = []
    for t in range(8):
        done = np.array([False, t == 5])
        r = loop.process(t, np.zeros((2, 4)), np.zeros(2), [scene(1.0, t + 1)] * 2, done, [scene(1.0)] * 2)
        shaped.append(r)
    assert np.all(np.stack(shaped) == 0)  # nothing at the queried step itself
    credits = loop.pop_credits()
    # env 0: queries at steps 3 and 7; env 1: step 3, episode end at 5, then nothing yet
    assert credits == [(0, 0, 3, 1.0), (1, 0, 3, 1.0), (1, 4, 5, 1.0), (0, 4, 7, 1.0)]
    rewards = np.zeros((8, 2, 1))
    apply_credits(rewards, credits, rollout_start=0)
    assert rewards[:, 0, 0].tolist() == [0.25] * 8
    assert rewards[:, 1, 0].tolist() == [0.25] * 4 + [0.5, 0.5, 0, 0]
    assert rewards.sum() == pytest.approx(sum(c[3] for c in credits))


def test_training_with_new_schedule_noise_and_reward_options(tmp_path):
    """A real run with uncertainty scheduling, noisy oracle, annealed weight and spread credit."""
    import csv
    import json

    out = tmp_path / "run"
    overrides = [
        "env.num_envs=2",
        "train.rsl_rl.num_steps_per_env=16",
        "train.total_steps=128",
        "eval.episodes=2",
        "feedback.schedule={name: uncertainty, rate: 0.25}",
        "feedback.options={mistake: 0.2, delay: 4, seed: 1}",
        "feedback.weight_schedule={final: 0.0}",
        "feedback.credit=spread",
    ]
    lafite("train", "configs/lift_oracle.yaml", "--out", str(out), "--no-progress", *sets(overrides))
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    queries = sum(int(r["queries"]) for r in rows)
    assert 0 < queries <= 0.25 * 128 + 2
    records = [json.loads(line) for line in open(out / "feedback.jsonl")]
    assert len(records) == queries
    assert all(r["schedule_reason"].startswith("value_change") for r in records)
    assert any(r["info"].get("pending") for r in records)


def test_spread_credit_starts_after_the_previous_query_even_a_neutral_one():
    class ThenGood:
        name = "then_good"

        def __init__(self):
            self.n = 0

        def judge(self, queries):
            self.n += 1
            return [Verdict(0 if self.n == 1 else 1) for _ in queries]

    loop = FeedbackLoop(
        LIFT,
        source=ThenGood(),
        scheduler=BUILTIN["every_k"](1, {"k": 4}),
        describe=lambda t, tr: "",
        num_envs=1,
        credit="spread",
    )
    loop.start([scene(1.0)])
    for t in range(8):
        loop.process(t, np.zeros((1, 4)), np.zeros(1), [scene(1.0, t + 1)], np.zeros(1, bool), [None])
    # neutral at step 3, good at step 7: the good one covers steps 4..7 only
    assert loop.pop_credits() == [(0, 4, 7, 1.0)]
