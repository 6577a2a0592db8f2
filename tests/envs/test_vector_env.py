"""PandaVectorEnv is a Gymnasium vector env: its API, its infos, and Gymnasium's own vector wrappers on it.

Gymnasium has no checker for vector envs (``gymnasium.utils.env_checker`` checks single envs; each
Lafite task passes it, tests/envs/test_tasks.py), so the checks here are the checker's, done on the
batch: spaces, return types, seeding determinism, options, and the autoreset mode. The strongest
one: the same seeded envs in Gymnasium's own ``SyncVectorEnv`` with same-step autoreset give the
same observations, rewards, terminations, truncations and ``infos`` (keys, masks and values).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv

from lafite_core.envs.panda_env import PandaTaskEnv
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.envs.vector_env import PandaVectorEnv, StepResult

HORIZON = 5
N = 2


@pytest.fixture(scope="module")
def venv():
    env = PandaVectorEnv({"task": BUILTIN_TASKS["lift"], "horizon": HORIZON}, num_envs=N, workers=2)
    yield env
    env.close()


def _actions(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1, 1, (N, 4)).astype(np.float32)


def _masks_match(infos: dict) -> None:
    """Every key has its ``_key`` boolean mask over the envs (recursively), as Gymnasium's convention has it."""
    for key, value in infos.items():
        if key.startswith("_"):
            assert key[1:] in infos, f"mask {key} without its key"
            assert value.dtype == bool and value.shape == (N,)
            continue
        assert f"_{key}" in infos, f"{key} has no mask _{key}"
        if isinstance(value, dict):
            _masks_match(value)
        else:
            assert len(value) == N


def test_is_a_gymnasium_vector_env_with_same_step_autoreset(venv):
    assert isinstance(venv, VectorEnv)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert venv.num_envs == N and venv.render_mode is None and venv.render() is None
    single = venv.single_observation_space
    assert isinstance(single, gym.spaces.Box) and single.shape == (venv.obs_dim,) and single.dtype == np.float32
    assert venv.observation_space.shape == (N, venv.obs_dim)
    assert venv.single_action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert venv.action_space.shape == (N, 4)

    obs, infos = venv.reset(seed=11)
    assert isinstance(infos, dict) and obs in venv.observation_space
    _masks_match(infos)
    assert infos["_scene"].all() and [s.step for s in infos["scene"]] == [0] * N
    assert infos["success"].dtype == bool and not infos["success"].any()
    again, _ = venv.reset(seed=11)  # the checker's reset-seed determinism
    assert np.array_equal(obs, again) and not np.array_equal(obs[0], obs[1])  # env i is seeded 11 + i

    rng = np.random.default_rng(0)
    ended = 0
    for t in range(1, 2 * HORIZON + 1):
        obs, rewards, terminated, truncated, infos = venv.step(venv.action_space.sample() if t == 1 else _actions(rng))
        assert obs in venv.observation_space
        assert rewards.shape == terminated.shape == truncated.shape == (N,)
        assert terminated.dtype == truncated.dtype == bool
        _masks_match(infos)
        assert infos["_crashed"].all() and not infos["crashed"].any()
        done = terminated | truncated
        if t % HORIZON:
            assert not done.any() and "final_obs" not in infos and "final_info" not in infos
            assert [s.step for s in infos["scene"]] == [t % HORIZON] * N
            continue
        ended += 1
        # same step: the episode ended at the horizon, obs is the next one's first
        assert truncated.all() and infos["_final_obs"].all() and infos["_final_info"].all()
        assert [s.step for s in infos["final_info"]["scene"]] == [HORIZON] * N
        assert [s.step for s in infos["scene"]] == [0] * N
        assert all(o in venv.single_observation_space for o in infos["final_obs"])
        res = StepResult.from_infos(obs, rewards, terminated, truncated, infos)
        assert res.scenes == list(infos["final_info"]["scene"]) and res.reset_scenes == list(infos["scene"])
    assert ended == 2


def test_same_as_gymnasiums_sync_vector_env(venv):
    """The same seeded envs stepped by Gymnasium's SyncVectorEnv (same-step autoreset) give the same
    obs, rewards, terminations, truncations and infos; only ``crashed`` is Lafite's own."""
    sync = SyncVectorEnv(
        [lambda: PandaTaskEnv(BUILTIN_TASKS["lift"], horizon=HORIZON)] * N, autoreset_mode=AutoresetMode.SAME_STEP
    )
    try:
        ours, ours_info = venv.reset(seed=3)
        theirs, theirs_info = sync.reset(seed=3)
        _same(ours_info, theirs_info)
        np.testing.assert_array_equal(ours, theirs)
        rng = np.random.default_rng(1)
        for _ in range(2 * HORIZON + 2):
            act = _actions(rng)
            a, b = venv.step(act), sync.step(act)
            for x, y in zip(a[:4], b[:4]):
                np.testing.assert_array_equal(x, y)
            info = dict(a[4])
            assert not info.pop("crashed").any() and info.pop("_crashed").all()
            _same(info, b[4])
    finally:
        sync.close()


def _same(ours: dict, theirs: dict) -> None:
    assert sorted(ours) == sorted(theirs)
    for key, value in ours.items():
        if isinstance(value, dict):
            _same(value, theirs[key])
        elif value.dtype == object:  # scenes, final observations
            for a, b in zip(value, theirs[key], strict=True):
                if a is None or b is None:
                    assert a is b, key
                else:
                    assert np.array_equal(a, b) if key == "final_obs" else a == b, key
        else:
            np.testing.assert_array_equal(value, theirs[key], err_msg=key)


def test_gymnasiums_vector_wrappers_work_on_it(venv):
    from gymnasium.wrappers.vector import ClipAction, DictInfoToList, RecordEpisodeStatistics

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = DictInfoToList(RecordEpisodeStatistics(ClipAction(venv)))
        obs, infos = env.reset(seed=0)
        assert obs.shape == (N, venv.obs_dim) and [set(i) for i in infos] == [{"scene", "success"}] * N
        for _ in range(HORIZON):
            obs, rewards, terminated, truncated, infos = env.step(np.full((N, 4), 5.0))  # clipped to [-1, 1]
        assert truncated.all() and isinstance(infos, list) and len(infos) == N
        for info in infos:
            assert info["episode"]["l"] == HORIZON and info["episode"]["r"] == 0.0
            assert info["final_info"]["scene"].step == HORIZON and info["scene"].step == 0
            assert info["final_obs"].shape == (venv.obs_dim,) and not info["crashed"]
    assert not [w for w in caught if "gymnasium" in str(w.filename) or "autoreset" in str(w.message)]


def test_options_and_stagger_set_the_first_episodes_length(venv):
    venv.reset(seed=0, options={"episode_steps": 2})
    venv.step(np.zeros((N, 4)))
    assert venv.step(np.zeros((N, 4)))[3].all()  # both cut short at 2 steps
    venv.stagger = True
    try:
        venv.reset(seed=0)  # env i's first episode is i * horizon / num_envs steps short: 5 and 3
        ends = [np.flatnonzero(venv.step(np.zeros((N, 4)))[3]).tolist() for _ in range(HORIZON)]
        assert ends == [[], [], [1], [], [0]]
    finally:
        venv.stagger = False


def test_without_a_horizon_the_vector_env_runs_to_the_tasks():
    env = PandaVectorEnv({"task": "nut_assembly_square"}, num_envs=2, workers=1, stagger=True)
    try:
        assert env.horizon == BUILTIN_TASKS["nut_assembly_square"].horizon == 200
        env.reset(seed=0)  # staggered by the task's horizon: env 1's first episode is 200 - 100 steps
        ends = [np.flatnonzero(env.step(np.zeros((2, 4)))[3]).tolist() for _ in range(100)]
        assert ends[-1] == [1] and not any(ends[:-1])
    finally:
        env.close()


def test_envs_without_an_info_are_masked_out(venv):
    """Infos are batched by Gymnasium's own ``VectorEnv._add_info``: an env without one (``None``, as in
    ``final_info`` for an episode that goes on) is masked out, nested dicts included."""
    frame = np.ones((2, 2), np.uint8)
    infos = venv._batch_infos([None, {"scene": "c", "success": True, "frame": frame, "final_info": {"x": 2.5}}])
    assert list(infos) == ["scene", "_scene", "success", "_success", "frame", "_frame", "final_info", "_final_info"]
    assert infos["scene"].tolist() == [None, "c"] and infos["_scene"].tolist() == [False, True]
    assert infos["success"].dtype == bool and infos["success"].tolist() == [False, True]
    assert infos["frame"].shape == (2, 2, 2) and infos["frame"].tolist() == [[[0, 0], [0, 0]], [[1, 1], [1, 1]]]
    assert infos["final_info"]["x"].tolist() == [0.0, 2.5] and infos["final_info"]["_x"].tolist() == [False, True]
    assert venv._batch_infos([None, None]) == {}


def test_a_worker_closes_its_envs_with_robosuites_collection_put_back():
    import gc

    from robosuite.utils import binding_utils

    from lafite_core.envs.vector_worker import close_envs

    envs = [PandaTaskEnv(task=BUILTIN_TASKS["lift"], horizon=HORIZON) for _ in range(2)]
    close_envs(envs)
    assert all(env._env.sim is None for env in envs)  # robosuite freed each sim
    assert binding_utils.gc is gc


def test_benchmark_timed_workers_report_their_parts_when_closed(tmp_path, monkeypatch):
    """``benchmarks/throughput.py --parts accounting`` times each worker's loop; a closed worker
    ends with ``os._exit``, so its totals must be written before (they once never came)."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import learner_timing

    with learner_timing.timed_run(tmp_path / "workers"):
        env = PandaVectorEnv({"task": BUILTIN_TASKS["lift"], "horizon": HORIZON}, num_envs=N, workers=1)
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros((N, 4), dtype=np.float32))
        env.close()
    totals = learner_timing.worker_totals(tmp_path / "workers")
    assert totals["workers"] == 1, totals
    assert totals["seconds"]["step"] > 0 and totals["wall_s"] > 0, totals
