"""The oracle on real robosuite scenes: approach is good, retreat is bad, farming pays nothing."""

import pytest
from conftest import run_policy
from scripted import Farmer, LiftSolver, approach, retreat

from lafite_core.tasks import BUILTIN_TASKS
from lafite_core.values import SceneState, Transition
from lafite_rule_oracle import RuleOracle, Thresholds, judge_transition

TASKS = sorted(BUILTIN_TASKS)
FINE = Thresholds(move=0.005)  # the rules at a threshold that the scripted half-speed motions cross every query


@pytest.mark.parametrize("name", TASKS)
def test_approach_good_retreat_bad(envs, name):
    env, task = envs[name], BUILTIN_TASKS[name]
    oracle = RuleOracle(task, FINE)
    _, _, scores = run_policy(env, lambda s: approach(task, s, 0.5), 16, oracle)
    assert scores and all(s == 1 for s in scores), scores
    _, _, scores = run_policy(env, lambda s: retreat(task, s, 0.5), 16, oracle)
    assert scores and all(s == -1 for s in scores), scores


@pytest.mark.parametrize("name", TASKS)
def test_farming_pays_nothing_under_default_reference(envs, name):
    env, task = envs[name], BUILTIN_TASKS[name]
    oracle = RuleOracle(task, FINE)
    farmed, _, _ = run_policy(env, Farmer(task), 96, oracle)
    honest, _, _ = run_policy(env, lambda s: approach(task, s, 0.5), 24, oracle)
    assert farmed <= 0, f"anchored reference paid {farmed} for farming"
    assert honest >= 4, f"a straight approach earned only {honest}"
    # the paper's reference (previous query) is farmable: this is why it is not the default
    paper, _, _ = run_policy(env, Farmer(task), 96, oracle, reference="since_last_query")
    assert paper > farmed


def test_scripted_solver_earns_positive_feedback_on_lift(envs):
    total, solved, scores = run_policy(envs["lift"], LiftSolver(), 100, RuleOracle(BUILTIN_TASKS["lift"]))
    assert solved and total >= 4 and scores[-1] == 1, (total, solved, scores)


def _scene(g, cube, grasped=False, closed=False):
    return SceneState(
        objects={"gripper": g, "cube": cube, "goal": (cube[0], cube[1], 0.9)}, grasped=grasped, gripper_closed=closed
    )


def test_rules_by_phase():
    lift = BUILTIN_TASKS["lift"]
    at = _scene((0, 0, 0.83), (0, 0, 0.83))
    assert judge_transition(lift, Transition(at, _scene((0, 0, 0.83), (0, 0, 0.83), closed=True)))[0] == 1
    assert judge_transition(lift, Transition(_scene((0, 0, 0.83), (0, 0, 0.83), closed=True), at))[0] == -1
    held = _scene((0, 0, 0.83), (0, 0, 0.83), grasped=True, closed=True)
    higher = _scene((0, 0, 0.86), (0, 0, 0.86), grasped=True, closed=True)
    assert judge_transition(lift, Transition(held, higher))[0] == 1
    assert judge_transition(lift, Transition(higher, held))[0] == -1
    dropped = _scene((0, 0, 0.86), (0, 0, 0.83), closed=True)
    score, reason = judge_transition(lift, Transition(higher, dropped))
    assert score == -1 and "lost the grasp" in reason
    assert judge_transition(lift, Transition(at, _scene((0, 0, 0.832), (0, 0, 0.83))))[0] == 0


def test_grasp_phase_rewards_centring_and_door_needs_the_handle_held():
    lift, door = BUILTIN_TASKS["lift"], BUILTIN_TASKS["door"]
    above = _scene((0, 0, 0.855), (0, 0, 0.83))  # 2.5 cm above the centre: inside near, too high to grasp
    centred = _scene((0, 0, 0.832), (0, 0, 0.83))
    score, reason = judge_transition(lift, Transition(above, centred))
    assert score == 1 and reason == "grasp: gripper 2.3 cm closer to cube"
    assert judge_transition(lift, Transition(centred, above))[0] == -1

    def at_handle(closed, angle=0.0):
        objects = {"gripper": (0.0, 0.0, 1.0), "handle": (0.0, 0.0, 1.01), "door": (0.0, -0.1, 1.0)}
        return SceneState(objects=objects, gripper_closed=closed, measures={"door_angle": angle})

    assert door.phase(at_handle(False)) == "grasp" and door.phase(at_handle(True)) == "open"
    assert judge_transition(door, Transition(at_handle(False), at_handle(True))) == (
        1,
        "grasp: closed the gripper at handle",
    )
    assert judge_transition(door, Transition(at_handle(True), at_handle(True, 0.05)))[0] == 1
    assert judge_transition(door, Transition(at_handle(True, 0.05), at_handle(True)))[0] == -1


def test_thresholds_are_configurable_and_validated():
    lift = BUILTIN_TASKS["lift"]
    a, b = _scene((0, 0, 1.0), (0, 0, 0.83)), _scene((0, 0, 0.99), (0, 0, 0.83))
    assert judge_transition(lift, Transition(a, b), Thresholds(move=0.005))[0] == 1
    assert judge_transition(lift, Transition(a, b), Thresholds(move=0.02))[0] == 0
    with pytest.raises(ValueError, match=r"feedback.options.move must be > 0; received -1"):
        Thresholds(move=-1)
    with pytest.raises(
        ValueError, match=r"unknown option 'mvoe'; valid options are \[.angle., .delay., .equal., .mistake., .move."
    ):
        RuleOracle.from_options(lift, {"mvoe": 0.1})
