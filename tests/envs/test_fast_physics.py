"""Fast physics reproduces stock robosuite 1.5.2: torques, trajectories, verdicts, worlds across processes."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from dataclasses import replace
from importlib import metadata

import numpy as np
import pytest
from scripted import LiftSolver, approach

from lafite_core.envs import fast_physics
from lafite_core.envs.panda_env import PandaTaskEnv
from lafite_core.envs.tasks import BUILTIN_TASKS

TASKS = sorted(BUILTIN_TASKS)


@pytest.fixture(scope="module")
def pairs():
    """A stock and a fast env per task (built once: building one takes ~1 s)."""
    made = {name: (PandaTaskEnv(name, physics="robosuite"), PandaTaskEnv(name, physics="fast")) for name in TASKS}
    yield made
    for stock, fast in made.values():
        stock.close()
        fast.close()


def test_robosuite_pin_matches_the_reproduced_release():
    """The fast path reads robosuite's private fields: moving the pin must fail here, loudly."""
    from conftest import REPO

    pins = [line.strip() for line in (REPO / "pyproject.toml").read_text().splitlines() if '"robosuite' in line]
    assert pins == [f'"robosuite=={fast_physics.ROBOSUITE_VERSION}",'], (
        f"pyproject must pin robosuite=={fast_physics.ROBOSUITE_VERSION} exactly; found {pins}"
    )
    assert metadata.version("robosuite") == fast_physics.ROBOSUITE_VERSION, (
        "installed robosuite differs from the release lafite_core.envs.fast_physics reproduces: re-verify the "
        "control law (tests/envs/test_fast_physics.py) before moving ROBOSUITE_VERSION"
    )


def _actions(task, rng, scene, t):
    """Seeded random actions, with scripted approach segments (contacts, grasps) in between."""
    if (t // 10) % 2 == 1:
        return approach(task, scene, speed=0.6 + 0.4 * rng.random())
    a = rng.uniform(-1, 1, 4)
    if rng.random() < 0.2:
        a[3] = -a[3]
    return a


@pytest.mark.parametrize("name", TASKS)
def test_fast_torques_equal_stock_on_reached_states(pairs, name):
    """On every sub-step of stock stepping (>= 500 states), the kernel's torques equal robosuite's."""
    stock, _ = pairs[name]
    env = stock._env
    errors, unclipped_errors, states = [], [], 0
    rng = np.random.default_rng(11)
    for ep in range(2):
        _, info = stock.reset(seed=ep)
        mirror = fast_physics.FastStepper(env)  # built after the reset, as PandaTaskEnv does
        arm = mirror.arm  # robosuite rebuilds its controllers at every reset
        n = mirror.n_sub
        original = env._pre_action

        def pre_action(action, policy_step=False, original=original, mirror=mirror, arm=arm):
            inf = np.full(len(mirror.dof), np.inf)
            original(action, policy_step)
            mirror._update_state()  # fresh state, except the first sub-step after reset (cached)
            goal_pos = mirror.origin_pos + np.dot(mirror.origin_ori, arm.goal_pos)
            goal_ori = np.ascontiguousarray(np.dot(mirror.origin_ori, arm.goal_ori))
            bias = env.sim.data.qfrc_bias[mirror.dof]
            args = (mirror.x, mirror.r, mirror.vel, mirror.jstate, mirror.mass, mirror.q, mirror.qd, mirror.q0)
            out, raw = np.zeros(len(mirror.dof)), np.zeros(len(mirror.dof))
            fast_physics.osc_position_torques(
                *args, goal_pos, goal_ori, mirror.kp, mirror.kd, bias, mirror.lo, mirror.hi, out
            )
            fast_physics.osc_position_torques(*args, goal_pos, goal_ori, mirror.kp, mirror.kd, bias, -inf, inf, raw)
            errors.append(np.abs(out - env.sim.data.ctrl[mirror.arm_act]).max())
            unclipped_errors.append(np.abs(raw - arm.torques).max())

        env._pre_action = pre_action
        try:
            scene = info["scene"]
            for t in range(15):
                _, _, term, trunc, info = stock.step(_actions(stock.task, rng, scene, t))
                scene = info["scene"]
                states += n
                if term or trunc:
                    break
        finally:
            del env._pre_action
    assert states >= 500
    assert max(errors) <= 1e-8, f"{name}: clipped torques differ by up to {max(errors):.3g} N m"
    assert max(unclipped_errors) <= 1e-8, f"{name}: torques differ by up to {max(unclipped_errors):.3g} N m"


def _rollout(env, seed, steps=100):
    """Seeded random rollout: per step the observation, eef position, joint positions/velocities, object positions.

    Random actions, not scripted ones: a scripted push into an object can reach a contact event
    that amplifies any rounding-level difference (1e-13 m/s added to one joint velocity of *stock*
    robosuite changes PickPlaceCan's can by 0.6 m 78 steps later), so trajectories are compared
    where the dynamics are not chaotic and torques on scripted contact states.
    """
    rng = np.random.default_rng(seed + 100)
    obs, info = env.reset(seed=seed)
    scene = info["scene"]
    sim = env._env.sim
    eef = env._env.robots[0].eef_site_id["right"]
    rows = []
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        scene = info["scene"]
        objects = np.concatenate([scene.position(o) for o in env.task.objects])
        rows.append(np.concatenate([obs, sim.data.site_xpos[eef], sim.data.qpos, sim.data.qvel, objects]))
        if term or trunc:
            break
    return np.stack(rows)


@pytest.mark.parametrize("name", TASKS)
def test_fast_trajectories_equal_stock(pairs, name):
    stock, fast = pairs[name]
    assert fast.physics_fallback is None
    for seed in (0, 1):
        a, b = _rollout(stock, seed), _rollout(fast, seed)
        assert a.shape == b.shape, f"{name}: episodes of different length ({len(a)} vs {len(b)})"
        assert len(a) == 100
        err = np.abs(a - b).max()
        assert err <= 1e-9, f"{name} seed {seed}: fast and stock trajectories differ by {err:.3g}"


def test_scripted_lift_gets_identical_oracle_verdicts(pairs):
    from conftest import run_policy

    from lafite_rule_oracle import RuleOracle

    stock, fast = pairs["lift"]
    results = []
    for env in (stock, fast):
        results.append(run_policy(env, LiftSolver(), 100, RuleOracle(env.task), seed=3))
    (total_a, solved_a, scores_a), (total_b, solved_b, scores_b) = results
    assert solved_a and solved_b
    assert scores_a == scores_b and len(scores_a) > 5 and total_a == total_b


def test_seeded_reset_fixes_object_sizes(pairs):
    _, fast = pairs["lift"]
    env = fast._env

    def cube():
        fast.reset(seed=s)
        return env.sim.model.geom_size[env.sim.model.geom_name2id("cube_g0")].copy()

    sizes = {}
    for s in (0, 1, 0):
        sizes.setdefault(s, []).append(cube())
    np.testing.assert_array_equal(sizes[0][0], sizes[0][1])
    assert not np.array_equal(sizes[0][0], sizes[1][0]), "different seeds drew the same cube"


WORLD_SCRIPT = """
import json, os, sys
import numpy as np
sys.path[:0] = [sys.argv[1], os.path.dirname(sys.argv[1])]  # tests/envs/ and tests/ (scripted.py)
from test_fast_physics import _rollout
from lafite_core.envs.panda_env import PandaTaskEnv
out = {}
for name in json.loads(sys.argv[2]):
    for physics in ("robosuite", "fast"):
        env = PandaTaskEnv(name, physics=physics)
        traj = _rollout(env, 0)
        env.reset(seed=0)
        m, d = env._env.sim.model, env._env.sim.data
        out[f"{name}/{physics}"] = {
            "geom_size": m.geom_size.tolist(), "body_pos": m.body_pos.tolist(),
            "qpos0": d.qpos.tolist(), "traj": traj.tolist(),
        }
        env.close()
print(json.dumps(out))
"""


def test_two_processes_with_one_seed_build_identical_worlds(tmp_path):
    """Object sizes, initial state and 100-step trajectories agree across processes, both physics paths."""
    from pathlib import Path

    here = str(Path(__file__).parent)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORLD_SCRIPT, here, json.dumps(TASKS)], stdout=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outs = [json.loads(p.communicate(timeout=600)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sorted(outs[0]) == sorted(f"{t}/{p}" for t in TASKS for p in ("robosuite", "fast"))
    for key in outs[0]:
        for field in ("geom_size", "body_pos", "qpos0", "traj"):
            assert outs[0][key][field] == outs[1][key][field], f"{key}: {field} differs between two processes"


def test_unsupported_setup_falls_back_to_stock_with_a_logged_reason(caplog):
    task = replace(BUILTIN_TASKS["lift"], robosuite_kwargs={"lite_physics": False})
    with caplog.at_level(logging.WARNING, logger="lafite.panda_env"):
        env = PandaTaskEnv(task, physics="fast")
    try:
        assert env.physics_fallback and "lite_physics" in env.physics_fallback
        assert env._stepper is None
        assert any("falls back to stock robosuite stepping" in r.getMessage() for r in caplog.records)
        env.reset(seed=0)
        assert env._stepper is None
        env.step(np.zeros(4, np.float32))
    finally:
        env.close()


def test_physics_is_validated():
    with pytest.raises(ValueError, match=r"physics must be one of \['fast', 'robosuite'\]; received 'quick'"):
        PandaTaskEnv("lift", physics="quick")


def test_episode_steps_option_truncates_early(pairs):
    _, fast = pairs["door"]
    fast.reset(seed=0, options={"episode_steps": 3})
    for _ in range(3):
        _, _, term, trunc, _ = fast.step(np.zeros(4, np.float32))
    assert trunc and not term
    fast.reset(seed=0)  # the next episode has the full horizon again
    for _ in range(3):
        assert not fast.step(np.zeros(4, np.float32))[3]
    with pytest.raises(ValueError, match=r"episode_steps'\] must be an integer in \[1, 100\]; received 0"):
        fast.reset(options={"episode_steps": 0})
