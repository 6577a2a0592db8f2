"""Corrective advice (feedback.advice): the oracle's direction toward each phase's target, the
agreement term's sign and scale, the loop's reward term over the actions until the next query,
its records, noisy advice, and the errors; without advice nothing changes (the golden test)."""

from types import SimpleNamespace

import numpy as np
import pytest
from rsl_rl.algorithms import PPO

from lafite_core import FeedbackSource, SceneState, Verdict
from lafite_core.config import ConfigError, config_from_dict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.advice import advise, agreement
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import FeedbackLog, FeedbackLoop, read_jsonl
from lafite_core.feedback.schedulers import EveryK
from lafite_core.values import Query, Transition
from lafite_rule_oracle import RuleOracle

LIFT, STACK, DOOR = BUILTIN_TASKS["lift"], BUILTIN_TASKS["stack"], BUILTIN_TASKS["door"]
CUBE = (0.0, 0.0, 0.83)


def lift_scene(g, closed=False, grasped=False, step=0):
    objects = {"gripper": tuple(g), "cube": CUBE, "goal": (0.0, 0.0, 0.9)}
    return SceneState(objects=objects, gripper_opening=0.08, gripper_closed=closed, grasped=grasped, step=step)


def test_the_oracle_points_toward_each_phases_target():
    assert advise(LIFT, lift_scene((0.1, -0.05, 1.0))) == (-1, 1, -1, -1)  # approach: to the cube, open
    assert advise(LIFT, lift_scene((0.005, 0.0, 0.85))) == (0, 0, -1, 1)  # grasp: onto it, close
    assert advise(LIFT, lift_scene((0.0, 0.0, 0.84), closed=True, grasped=True)) == (0, 0, 1, 1)  # lift: up
    goal = (0.2, 0.0, 0.88)

    def stack(cube_a):
        objects = {"gripper": cube_a, "cubeA": cube_a, "cubeB": goal, "goal": goal}
        return SceneState(objects=objects, gripper_closed=True, grasped=True)

    assert advise(STACK, stack((0.0, 0.0, 0.85))) == (0, 0, 1, 1)  # transport: up first
    assert advise(STACK, stack((0.0, 0.0, 0.95))) == (1, 0, 0, 1)  # then over the goal
    assert advise(STACK, stack((0.2, 0.0, 0.95))) == (0, 0, -1, 1)  # over it: down onto it
    assert advise(STACK, stack((0.2, 0.0, 0.89))) == (0, 0, 0, -1)  # at the goal: let go
    handle = {"gripper": (0.0, 0.0, 1.0), "handle": (0.0, 0.0, 1.0)}
    assert advise(DOOR, SceneState(objects=handle, gripper_closed=True, measures={"door_angle": 0.1})) is None
    assert advise(LIFT, SceneState(objects=lift_scene(CUBE).objects, success=True)) is None


def test_agreement_has_the_documented_sign_and_scale():
    assert agreement([1.0, 0.0, -1.0, 1.0], [1, 0, -1, 1]) == 1.0
    assert agreement([-0.5, 0.3, 0.5, -1.0], [1, 0, -1, 1]) == pytest.approx(-2 / 3)
    assert agreement([3.0, 0, 0, 0], [1, 0, 0, 0]) == 1.0  # actions clipped to [-1, 1]
    assert agreement([1.0, 1.0, 1.0, 1.0], [0, 0, 0, 0]) == 0.0


class Advisor(FeedbackSource):
    name = "advisor"

    def __init__(self, advice):
        self.advice = advice

    def judge(self, queries):
        return [Verdict(1, source=self.name, advice=self.advice) for _ in queries]


def drive(loop, actions, horizon=None):
    loop.start([lift_scene((0.0, 0.0, 1.0))])
    out = []
    for t, a in enumerate(actions):
        done = np.array([horizon is not None and (t + 1) % horizon == 0])
        after = lift_scene((0.0, 0.0, 1.0 - 0.001 * t), step=t + 1)
        r = loop.process(t, np.array([a]), np.zeros(1), [after], done, [lift_scene((0, 0, 1.0))] if done[0] else [None])
        out.append(float(r[0]))
    return out


def test_each_action_until_the_next_query_earns_its_agreement_with_the_advice(tmp_path):
    log = FeedbackLog(tmp_path / "feedback.jsonl")
    loop = FeedbackLoop(
        LIFT, source=Advisor((0, 0, -1, 0)), scheduler=EveryK(1, k=3), describe=describe_transition, num_envs=1,
        advice="reward", advice_weight=0.2, log=log,
    )  # fmt: skip
    actions = [(0.0, 0.0, -1.0, 0.0)] * 3 + [(0.0, 0.0, 0.5, 0.0)] * 3
    rewards = drive(loop, actions)
    log.close()
    # queries at steps 2 and 5 (+1 each); the advice of step 2 covers the actions of steps 3..5
    assert rewards == pytest.approx([0.0, 0.0, 1.0, -0.1, -0.1, 1.0 - 0.1])
    rows = read_jsonl(tmp_path / "feedback.jsonl")
    assert [r["advice"] for r in rows] == [[0, 0, -1, 0]] * 2
    off = FeedbackLoop(LIFT, source=Advisor(None), scheduler=EveryK(1, k=3), describe=describe_transition, num_envs=1)
    assert drive(off, actions) == [0.0, 0.0, 1.0, 0.0, 0.0, 1.0]  # no advice, no term


def test_an_episodes_end_drops_the_advice():
    loop = FeedbackLoop(
        LIFT, source=Advisor((1, 0, 0, 0)), scheduler=EveryK(1, k=2), describe=describe_transition, num_envs=1,
        advice="reward", advice_weight=1.0,
    )  # fmt: skip
    rewards = drive(loop, [(1.0, 0, 0, 0)] * 4, horizon=2)  # queried at the last step of each episode
    assert rewards == [0.0, 1.0, 0.0, 1.0]  # the advice given at an episode's end never pays in the next


def test_the_oracle_advises_only_when_asked_and_noise_flips_axes():
    q = Query(0, 3, "lift", Transition(lift_scene((0.1, 0, 1.0)), lift_scene((0.1, 0, 0.95), step=4)), "", "approach")
    plain = RuleOracle.from_options(LIFT, {}, SimpleNamespace(advice=False)).judge([q])[0]
    assert plain.advice is None
    (v,) = RuleOracle.from_options(LIFT, {}, SimpleNamespace(advice=True)).judge([q])
    assert v.score == 1 and v.advice == (-1, 0, -1, -1)
    (noisy,) = RuleOracle.from_options(LIFT, {"mistake": 1.0}, SimpleNamespace(advice=True)).judge([q])
    assert noisy.advice == (1, 0, 1, 1) and noisy.info["advice_flipped"] == 3 and noisy.score == -1
    only = RuleOracle.from_options(LIFT, {"advice_mistake": 1.0}, SimpleNamespace(advice=True)).judge([q])[0]
    assert only.advice == (1, 0, 1, 1) and only.score == 1  # noisy advice, exact verdict
    silent = RuleOracle.from_options(LIFT, {"gives_advice": False}, SimpleNamespace(advice=True)).judge([q])[0]
    assert silent.advice is None and silent.score == 1  # its own switch: verdicts only, in a run that uses advice


def test_bad_advice_settings_and_values_are_one_line():
    with pytest.raises(ConfigError, match=r"advice: expected one of \['off', 'reward', 'loss'\], received 'demo'"):
        config_from_dict({"feedback": {"advice": "demo"}})
    with pytest.raises(ConfigError, match=r"feedback.advice_step: must be in \(0, 2\], received 0.0"):
        config_from_dict({"feedback": {"advice": "loss", "advice_step": 0}})
    with pytest.raises(ValueError, match=r"Verdict.advice must be 4 signs \(dx, dy, dz, gripper\)"):
        Verdict(1, advice=(2, 0, 0, 0))
    assert config_from_dict({"feedback": {"advice": "reward"}}).feedback.advice_weight == 0.1


class NoAdvicePPO(PPO):
    """An algorithm class with rsl-rl's PPO but not Lafite's advice pass (``feedback.advice: loss``
    must refuse it before training)."""


def test_the_advice_loss_refuses_a_recurrent_actor_and_an_algorithm_without_the_pass():
    from lafite_core.training.runner import check_rsl_rl

    rnn = {"class_name": "RNNModel", "hidden_dims": [32], "rnn_hidden_dim": 16, "distribution_cfg":
           {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}}  # fmt: skip
    cfg = config_from_dict({"feedback": {"advice": "loss"}, "train": {"rsl_rl": {"actor": rnn}}})
    with pytest.raises(ConfigError, match=r"advice: loss takes a feed-forward actor; .*recurrent \(RNNModel\)"):
        check_rsl_rl(cfg)
    check_rsl_rl(config_from_dict({"feedback": {"advice": "reward"}, "train": {"rsl_rl": {"actor": rnn}}}))
    own = {"algorithm": {"class_name": f"{__name__}:NoAdvicePPO"}}
    with pytest.raises(ConfigError, match=r"needs store_advice\(\) and advice_update\(\) .* NoAdvicePPO lacks"):
        check_rsl_rl(config_from_dict({"feedback": {"advice": "loss"}, "train": {"rsl_rl": own}}))


def _ppo_with_a_rollout(advice, num_envs=8, steps=4):
    """rsl-rl's PPO as Lafite builds it (LafitePPO), one rollout of random observations stored with
    ``advice`` on every step; returns it and the stored observations."""
    import torch
    from rsl_rl.env import VecEnv
    from tensordict import TensorDict

    from lafite_core.training.runner import make_runner

    torch.manual_seed(0)
    cfg = config_from_dict({"env": {"num_envs": num_envs}, "train": {"rsl_rl": {"num_steps_per_env": steps}}})

    class Probe(VecEnv):
        num_actions, max_episode_length, device, cfg = 4, 10, "cpu", {}
        episode_length_buf = torch.zeros(num_envs, dtype=torch.long)

        def __init__(self):
            self.num_envs = num_envs

        def get_observations(self):
            return TensorDict({"policy": torch.zeros(num_envs, 8)}, batch_size=[num_envs])

        def step(self, actions):
            raise NotImplementedError

    alg = make_runner(Probe(), cfg, None, None).alg
    with torch.inference_mode():
        for _ in range(steps):
            obs = TensorDict({"policy": torch.randn(num_envs, 8)}, batch_size=[num_envs])
            alg.act(obs)
            alg.store_advice(np.tile(np.asarray(advice, dtype=np.float32), (num_envs, 1)))
            zeros = torch.zeros(num_envs)
            alg.process_env_step(obs, zeros, zeros, {"time_outs": zeros})
    return alg, alg.storage.observations.flatten(0, 1).clone()


@pytest.mark.parametrize("sign", [1, -1])
def test_the_advice_pass_pulls_the_policy_mean_along_the_advice_and_leaves_the_critic(sign):
    import torch

    alg, obs = _ppo_with_a_rollout((sign, 0, 0, 0))
    with torch.no_grad():
        before = alg.actor(obs).clone()
    critic = [p.detach().clone() for p in alg.critic.parameters()]
    loss = alg.advice_update(weight=1.0, step=0.5)
    with torch.no_grad():
        after = alg.actor(obs)
    assert loss > 0 and alg.advice is None  # the next rollout stores its own advice
    assert sign * (after[:, 0] - before[:, 0]).mean() > 0.005  # toward the taken action + 0.5 x the advice
    assert all(torch.equal(a, b) for a, b in zip(critic, alg.critic.parameters()))
    # its own optimizer: PPO's Adam holds no moment of the pass (nor would it steer the pass), and
    # the pass's Adam is in the checkpoint, back after a load
    assert alg.optimizer.state_dict()["state"] == {} and all(p.grad is None for p in alg.actor.parameters())
    saved = alg.save()
    other, _ = _ppo_with_a_rollout((sign, 0, 0, 0))
    other.load(saved, None, strict=True)
    theirs, ours = other.advice_optimizer.state_dict()["state"], alg.advice_optimizer.state_dict()["state"]
    assert theirs.keys() == ours.keys() and len(ours) > 0
    assert all(torch.equal(theirs[k]["exp_avg"], ours[k]["exp_avg"]) for k in ours)


def test_the_advice_pass_does_nothing_without_weight_or_advice():
    import torch

    for weight, advice in ((0.0, (1, 0, 0, 0)), (1.0, (0, 0, 0, 0))):
        alg, obs = _ppo_with_a_rollout(advice)
        actor = [p.detach().clone() for p in alg.actor.parameters()]
        assert alg.advice_update(weight=weight, step=0.5) == 0.0
        assert all(torch.equal(a, b) for a, b in zip(actor, alg.actor.parameters()))


def test_a_run_with_the_advice_loss_trains_and_logs_it(tmp_path):
    from conftest import lafite, sets
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    over = ["task=lift", "env.num_envs=4", "env.workers=1", "env.horizon=20", "train.total_steps=256",
            "train.rsl_rl.num_steps_per_env=16", "eval.episodes=1", "feedback.advice=loss"]  # fmt: skip
    lafite("train", "--out", str(tmp_path / "run"), "--no-progress", *sets(over))
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    losses = [e.value for e in events.Scalars("Loss/advice")]
    assert len(losses) == 256 // (4 * 16) and losses[0] > 0  # one pass per iteration, annealed
    assert losses[-1] < losses[0] * 1.5
    assert any("advice" in r for r in read_jsonl(tmp_path / "run" / "feedback.jsonl"))  # the oracle advised


PHRASINGS = {
    "good move\nnext: down, close the gripper": (0, 0, -1, 1),
    "bad move. next: move +x and down": (1, 0, -1, 0),
    "Next: -y, open": (0, -1, 0, -1),
    "good move; next: increase x, decrease z": (1, 0, -1, 0),
    "next: move up while holding the cube": (0, 0, 1, 0),
    "next: x+ y- z-": (1, -1, -1, 0),
    "next: lower the gripper onto the cube and grasp it": (0, 0, -1, 1),
    "NEXT: +Z": (0, 0, 1, 0),
    "next: open the gripper and move down by 2 cm": (0, 0, -1, -1),
    "cannot tell\nnext: -x, -y, down, open": (-1, -1, -1, -1),
    "next: lower z": (0, 0, -1, 0),
    # no advice rather than a guess
    "good move": None,
    "next: keep going": None,
    "next: up or down": None,
    "next: don't move down": None,
    "next: move left": None,  # whose left?
    "next: forward a bit": None,
    "good move\nnext: +x -x": None,
}


@pytest.mark.parametrize("text", list(PHRASINGS))
def test_the_advice_parser_on_real_phrasings(text):
    from lafite_core.feedback.advice import parse_advice

    assert parse_advice(text) == PHRASINGS[text]


def test_an_llm_teacher_is_asked_for_advice_and_its_reply_becomes_the_verdicts(tmp_path):
    import gymnasium as gym
    from openai_server import FakeOpenAI

    from lafite_core import FeedbackWrapper
    from lafite_core.feedback.advice import ADVICE_PROMPT

    server = FakeOpenAI(default=("reply", "good move\nnext: down, close"), models=["judge"])
    try:
        env = FeedbackWrapper(
            gym.make("lafite/PandaLift-v0", horizon=8), source="llm_openai", advice="reward", out=tmp_path,
            options={"base_url": server.base_url, "model": "judge", "tools": "none"},
        )  # fmt: skip
        env.reset(seed=0)
        infos = [env.step(np.array([0.0, 0.0, -1.0, 1.0], dtype=np.float32))[-1]["lafite"] for _ in range(8)]
        env.close()
    finally:
        server.close()
    system = server.requests[-1]["messages"][0]["content"]
    assert ADVICE_PROMPT in system
    rows = read_jsonl(tmp_path / "feedback.jsonl")
    assert rows and all(r["advice"] == [0, 0, -1, 1] and r["score"] == 1 for r in rows)
    # the steps after the first query follow the advice (down, close): +0.1 each beside the verdicts
    after = [i for i in infos[4:] if not i["queried"]]
    assert after and all(i["feedback"] == pytest.approx(0.1) for i in after)
