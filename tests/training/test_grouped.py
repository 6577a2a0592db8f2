"""``env.groups``: PPO's rollout overlapped with stepping computes what ``groups: 1`` computes."""

import csv
import os
import signal
import threading
import time

import numpy as np
import pytest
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


def _rows_do_not_depend_on_the_batch() -> bool:
    """Whether this machine's float32 matrix products and Gaussian sampler give a group of 4 envs the
    rows that the whole batch of 8 gives (what makes ``groups: 2`` bit-identical to ``groups: 1``)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as training runs
    try:
        torch.manual_seed(0)
        layers = [torch.nn.Linear(40, 256), torch.nn.ELU(), torch.nn.Linear(256, 256), torch.nn.ELU()]
        net = torch.nn.Sequential(*layers, torch.nn.Linear(256, 4))
        x = torch.randn(8, 40)
        with torch.inference_mode():
            whole, parts = net(x), torch.cat([net(x[:4]), net(x[4:])])
        torch.manual_seed(1)
        drawn = torch.normal(whole, torch.ones_like(whole))
        torch.manual_seed(1)
        drawn_parts = torch.cat([torch.normal(h, torch.ones_like(h)) for h in (whole[:4], whole[4:])])
        return torch.equal(whole, parts) and torch.equal(drawn, drawn_parts)
    finally:
        torch.set_num_threads(threads)


def test_two_groups_give_the_run_of_one(tmp_path):
    """Where a group's rows are the whole batch's (this machine, CI's), the grouped run is the run
    of ``groups: 1``; elsewhere it must at least be reproducible with itself."""
    same_rows = _rows_do_not_depend_on_the_batch()
    runs = {"one": (tmp_path / "one", 1 if same_rows else 2), "two": (tmp_path / "two", 2)}
    for out, g in runs.values():
        lafite("train", "configs/lift_oracle.yaml", *sets([*SMALL, f"env.groups={g}"]), "--out", str(out))

    def metrics(run):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(open(run / "metrics.csv"))]

    def feedback(run):
        return [{k: v for k, v in r.items() if k != "latency_s"} for r in read_jsonl(run / "feedback.jsonl")]

    one, two = runs["one"][0], runs["two"][0]
    assert len(metrics(two)) == 4 and metrics(two) == metrics(one)  # losses and action std included
    assert len(feedback(two)) == 4 * 32 and feedback(two) == feedback(one)
    assert (two / "eval.json").read_text() == (one / "eval.json").read_text()
    assert yaml.safe_load((two / "config.yaml").read_text())["env"]["groups"] == 2  # archives tell them apart


def test_a_group_steps_while_the_other_is_kept_and_a_dead_worker_is_replaced():
    from lafite_core.envs.tasks import BUILTIN_TASKS
    from lafite_core.envs.vector_env import PandaVectorEnv, WorkerCrashed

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
        # a rollout stopped early, after a gather with every group's next step already sent: those steps
        # are still owed (a further send is refused) and dropped, so a reset reads a reset's reply
        parts.send(acts[1])
        parts.receive([0])
        parts.send(acts[2], [0])
        parts.receive([1])
        parts.send(acts[2], [1])
        parts.gather()
        with pytest.raises(RuntimeError, match="env worker 0 was sent a step before its last one was received"):
            parts.send(acts[1], [0])
        assert np.array_equal(parts.reset(seed=3)[0], whole.reset(seed=3)[0])
        # one crash too many while a group waits: the run fails, and the drain on its way out owes
        # nothing to the worker whose reply was already read (it returns instead of blocking)
        parts.max_restarts = parts.restarts
        parts.send(acts[0])
        os.kill(parts.worker_pids[1], signal.SIGKILL)
        with pytest.raises(WorkerCrashed, match="more than env.max_worker_restarts=1"):
            parts.receive([0, 1])
        drain = threading.Thread(target=parts.drain, daemon=True)
        drain.start()
        drain.join(timeout=30)
        assert not drain.is_alive()
    finally:
        whole.close()
        parts.close()
