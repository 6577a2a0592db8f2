"""``env.groups``: PPO's rollout overlapped with stepping computes what ``groups: 1`` computes."""

import csv
import os
import signal
import time

import numpy as np
import yaml
from conftest import lafite, sets

from lafite_core.feedback.loop import read_jsonl

# 8 envs on 2 workers: 2 groups of 4 envs, 16 action values each (the sampler's block size)
SMALL = [
    "env.num_envs=8",
    "env.workers=2",
    "env.horizon=20",
    "train.total_steps=512",
    "train.rsl_rl.num_steps_per_env=16",
    "eval.episodes=3",
]
TIMING = {"steps_per_s", "wall_s", "collect_s", "learn_s", "mean_latency_s", "model_train_s", "model_predict_s"}


def test_two_groups_give_the_run_of_one(tmp_path):
    runs = {g: tmp_path / f"groups{g}" for g in (1, 2)}
    for g, out in runs.items():
        lafite("train", "configs/lift_oracle.yaml", *sets([*SMALL, f"env.groups={g}"]), "--out", str(out))

    def metrics(run):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(open(run / "metrics.csv"))]

    def feedback(run):
        return [{k: v for k, v in r.items() if k != "latency_s"} for r in read_jsonl(run / "feedback.jsonl")]

    one, two = runs[1], runs[2]
    assert len(metrics(two)) == 4 and metrics(two) == metrics(one)  # losses and action std included
    assert len(feedback(two)) == 4 * 32 and feedback(two) == feedback(one)
    assert (two / "eval.json").read_text() == (one / "eval.json").read_text()
    assert yaml.safe_load((two / "config.yaml").read_text())["env"]["groups"] == 2  # archives tell them apart


def test_a_group_steps_while_the_other_is_kept_and_a_dead_worker_is_replaced():
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.envs.vector_env import PandaVectorEnv

    kwargs = {"task": BUILTIN_TASKS["lift"], "horizon": 50}
    whole, parts = (PandaVectorEnv(kwargs, num_envs=4, workers=2) for _ in range(2))
    try:
        assert parts.worker_groups(2) == [[0], [1]] and parts.group_envs([1]) == [2, 3]
        rng = np.random.default_rng(0)
        for venv in (whole, parts):
            venv.reset(seed=3)
        acts = [rng.uniform(-1, 1, (4, 4)).astype(np.float32) for _ in range(3)]
        expected = [whole.step(a) for a in acts]
        # pipelined as the grouped rollout does: a group gets its next step before the last is gathered
        parts.send(acts[0])
        for k in (1, 2):
            obs0 = parts.receive([0])
            parts.send(acts[k], [0])
            obs1 = parts.receive([1])
            parts.send(acts[k], [1])
            got = parts.gather()
            assert np.array_equal(np.concatenate([obs0, obs1]), got[0])
            for a, b in zip(got[:4], expected[k - 1][:4]):
                assert np.array_equal(a, b)
            assert list(got[4]["scene"]) == list(expected[k - 1][4]["scene"])
        assert np.array_equal(parts.gather()[0], expected[2][0])
        # a worker killed while its group waits: replaced, its envs reported crashed and truncated
        os.kill(parts.worker_pids[1], signal.SIGKILL)
        time.sleep(0.5)
        parts.send(acts[0], [0])
        parts.receive([0])
        parts.send(acts[0], [1])
        _, _, terminated, truncated, infos = parts.gather()
        assert infos["crashed"].tolist() == [False, False, True, True]
        assert truncated[2:].all() and parts.restarts == 1
    finally:
        whole.close()
        parts.close()
