"""The oracle on real robosuite scenes: approach is good, retreat is bad, farming pays nothing."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import run_policy
from scripted import Farmer, LiftSolver, approach, retreat, toward

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.values import Query, SceneState, Transition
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


@pytest.mark.parametrize("name", ["lift", "door"])
def test_farming_pays_nothing_when_a_feedback_model_answers(envs, name):
    """A model taught by the oracle answers every query of the farmer: its verdicts move the
    anchored reference as the oracle's would, so farming pays it nothing either."""
    from dataclasses import replace as replace_options

    from lafite_core.feedback.asking import make_asker
    from lafite_core.feedback.model import BUILTIN

    env, task = envs[name], BUILTIN_TASKS[name]
    oracle = RuleOracle(task, FINE)
    model = make_asker(task, {"budget": 10**6, "warmup": 0, "retrain_every": 5, "steps": 300}, BUILTIN, seed=0)
    for seed in range(3):  # the oracle answers every query of straight approaches and retreats
        for speed in (0.5, 0.25):
            run_policy(env, lambda s, v=speed: approach(task, s, v), 24, oracle, seed=seed, model=model)
            run_policy(env, lambda s, v=speed: retreat(task, s, v), 24, oracle, seed=seed, model=model)
    model.options = replace_options(model.options, budget=model.spent)  # from here on only the model answers
    model.end_round()
    model.metrics()
    farmed, _, asked = run_policy(env, Farmer(task), 96, oracle, model=model)
    verdicts = model.metrics()
    assert not asked and verdicts["model_verdicts"] == 24 and verdicts["model_neutral"] < 1.0, verdicts
    assert farmed <= 0, f"the model's verdicts paid {farmed} for farming"
    honest, _, _ = run_policy(env, lambda s: approach(task, s, 0.5), 24, oracle, model=model)
    assert honest >= 3, f"the model paid a straight approach only {honest}"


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
    # 1 cm of centring inside near: under move (2 cm) nothing, with near_move 5 mm +1 (and -1 back)
    nearer = _scene((0, 0, 0.845), (0, 0, 0.83))
    assert judge_transition(lift, Transition(above, nearer)) == (0, "grasp: at cube, no change")
    fine = Thresholds(near_move=0.005)
    assert judge_transition(lift, Transition(above, nearer), fine) == (1, "grasp: gripper 1.0 cm closer to cube")
    assert judge_transition(lift, Transition(nearer, above), fine) == (-1, "grasp: gripper 1.0 cm farther from cube")
    # outside near the approach keeps move's threshold
    far, less_far = _scene((0, 0, 0.93), (0, 0, 0.83)), _scene((0, 0, 0.92), (0, 0, 0.83))
    assert judge_transition(lift, Transition(far, less_far), fine)[0] == 0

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
    with pytest.raises(ValueError, match=r"feedback.rules.move must be > 0; received -1"):
        Thresholds(move=-1)
    with pytest.raises(
        ValueError,
        match=r"unknown option 'mvoe'; valid options are \[.advice_mistake., .angle., .close_xy., .delay., .equal.,",
    ):
        RuleOracle.from_options(lift, {"mvoe": 0.1})


class Recording(FeedbackSource):
    """The oracle, remembering each query's phase and verdict."""

    name = "recording"

    def __init__(self, task):
        self.oracle, self.seen = RuleOracle(task), []

    def judge(self, queries):
        out = self.oracle.judge(queries)
        self.seen += [(q.phase, v.score, v.text) for q, v in zip(queries, out)]
        return out


class CanSolver:
    """PickPlaceCan: over the can with the fingers open, down around it, close, up over the bin walls, across, drop."""

    def __init__(self):
        self.stage, self.n = "above", 0

    def __call__(self, s):
        g, c, goal = (np.asarray(s.position(n)) for n in ("gripper", "can", "goal"))
        if self.stage == "above":  # line up 7 cm above the can's centre: its top is 4 cm above it
            if np.linalg.norm(g[:2] - c[:2]) > 0.006 or g[2] > c[2] + 0.09:
                return np.append(toward(s, c + [0, 0, 0.07], gain=20), -1.0)
            self.stage = "down"
        if self.stage == "down":  # the open fingers (8 cm) straddle the can (5 cm)
            if g[2] > c[2] + 0.015:
                return np.append(toward(s, c + [0, 0, 0.005], gain=20), -1.0)
            self.stage = "close"
        if self.stage == "close":
            self.n += 1
            if self.n < 5:
                return np.array([0, 0, 0, 1.0])
            self.stage = "carry"
        if self.stage == "carry":  # rise to the goal's height, travel once the can clears the walls
            if np.linalg.norm(goal[:2] - c[:2]) > 0.012 or c[2] < goal[2] - 0.02:
                v = np.append((goal[:2] - c[:2]) * (1.0 if c[2] > goal[2] - 0.03 else 0.3), goal[2] - c[2])
                return np.append(np.clip(v * 20, -1, 1), 1.0)
            self.stage, self.n = "release", 0
        self.n += 1
        return np.array([0, 0, 0, -1.0]) if self.n < 8 else np.array([0, 0, 1.0, -1.0])


@pytest.fixture(scope="module")
def long_env():
    """``long_env(task, horizon)``: an env with room for a whole scripted solution, made once per module.

    PickPlaceCan's takes 72-108 steps on seeds 0-19 (150), Stack's ~80 (120).
    """
    from lafite_core.envs.panda_env import PandaTaskEnv

    made = {}

    def get(name, horizon):
        if name not in made:
            made[name] = PandaTaskEnv(name, horizon=horizon)
        return made[name]

    yield get
    for env in made.values():
        env.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_pick_place_can_is_good_in_every_phase(long_env, seed):
    task = BUILTIN_TASKS["pick_place_can"]
    teacher = Recording(task)
    total, solved, scores = run_policy(long_env("pick_place_can", 150), CanSolver(), 150, teacher, seed=seed)
    assert solved and scores[-1] == 1, (solved, teacher.seen)
    assert min(scores) >= 0, [t for t in teacher.seen if t[1] < 0]  # no bad verdict anywhere on the way
    # a query's phase is its reference state's: "place" (holding the can over the compartment) is
    # asked about only when a verdict anchored there; the release and the solve are +1 either way
    for phase in ("approach", "grasp", "transport"):
        got = [score for p, score, _ in teacher.seen if p == phase]
        assert got and got.count(1) >= 1, (phase, teacher.seen)
    transport = [score for p, score, _ in teacher.seen if p == "transport"]
    assert transport.count(1) >= 0.8 * len(transport), transport  # neutral: the last 2 cm
    assert "task solved" in teacher.seen[-1][2]


def _can(can, grasped=True, clearance=0.96):
    goal = (0.2, 0.4, clearance)
    return SceneState(
        objects={"gripper": (can[0], can[1], can[2] + 0.01), "can": can, "goal": goal},
        grasped=grasped,
        gripper_closed=True,
        measures={"clearance_z": clearance},
    )


def test_carry_over_the_bin_walls():
    task = BUILTIN_TASKS["pick_place_can"]
    at_wall, lifted = _can((0.09, -0.05, 0.89)), _can((0.09, -0.05, 0.96))
    # lifting the can 7 cm at the first wall: progress (along the straight line it is 0.5 cm)
    assert judge_transition(task, Transition(at_wall, lifted)) == (1, "transport: can 7.0 cm closer to goal")
    assert judge_transition(task, Transition(lifted, at_wall))[0] == -1
    straight = [replace(s, measures={}) for s in (at_wall, lifted)]
    assert judge_transition(task, Transition(*straight))[0] == 0
    # across at the clearance height, and released over the compartment
    over = _can((0.2, 0.39, 0.96))
    assert judge_transition(task, Transition(lifted, over))[0] == 1
    assert task.phase(over) == "place"
    assert judge_transition(task, Transition(over, _can((0.2, 0.39, 0.95), grasped=False))) == (
        1,
        "released can at the goal",
    )
    assert judge_transition(task, Transition(lifted, _can((0.09, -0.05, 0.95), grasped=False)))[0] == -1


def _cubes(cube_a, grasped=True):
    """Stack: cubeB at the origin on the table (z 0.825), the goal 4.5 cm above it, clearance 3 cm over that."""
    objects = {"gripper": (cube_a[0], cube_a[1], cube_a[2] + 0.01), "cubeA": cube_a, "cubeB": (0.0, 0.0, 0.825)}
    objects["goal"] = (0.0, 0.0, 0.87)
    return SceneState(objects=objects, grasped=grasped, gripper_closed=True, measures={"clearance_z": 0.90})


def test_stack_carry_goes_over_cube_b_and_down_onto_it():
    task = BUILTIN_TASKS["stack"]
    held, lifted = _cubes((0.09, 0.0, 0.85)), _cubes((0.09, 0.0, 0.90))
    # lifting cubeA 5 cm beside cubeB, up to the clearance: progress; along the straight line to
    # the goal (9 cm across, 2 cm up) it is 0.3 cm farther, no progress: only the carry along the
    # table, into cubeB's side, paid there
    assert judge_transition(task, Transition(held, lifted)) == (1, "transport: cubeA 5.0 cm closer to goal")
    straight = [replace(s, measures={}) for s in (held, lifted)]
    assert judge_transition(task, Transition(*straight)) == (0, "transport: cubeA 0.3 cm no progress toward goal")
    # pushed across the table against cubeB's side: the way over it is no shorter
    assert judge_transition(task, Transition(held, _cubes((0.05, 0.0, 0.85))))[0] == 1  # 4 cm across
    at_side = _cubes((0.045, 0.0, 0.85))
    assert judge_transition(task, Transition(at_side, _cubes((0.045, 0.0, 0.90))))[0] == 1  # up from there
    # across at the clearance height, then down onto cubeB within the column over it
    over = _cubes((0.005, 0.0, 0.90))
    assert judge_transition(task, Transition(lifted, over))[0] == 1
    assert judge_transition(task, Transition(over, _cubes((0.005, 0.0, 0.875)))) == (
        1,
        "transport: cubeA 2.3 cm closer to goal",
    )
    # down beside cubeB, outside the column: farther along the way over it
    assert judge_transition(task, Transition(_cubes((0.04, 0.0, 0.90)), _cubes((0.04, 0.0, 0.87))))[0] == -1
    # no cliff at the column's edge: the way in over it shrinks step by step
    ways = [task.carry_distance(_cubes((x / 1000, 0.0, 0.90))) for x in range(30, -1, -1)]
    assert all(b <= a + 1e-9 for a, b in zip(ways, ways[1:])) and max(np.diff(ways)) > -0.002, ways
    dropped = _cubes((0.005, 0.0, 0.874), grasped=False)
    assert judge_transition(task, Transition(_cubes((0.005, 0.0, 0.875)), dropped)) == (1, "released cubeA at the goal")


def test_nut_is_carried_over_the_peg_and_down_it(envs):
    """The nut's way to the peg's foot: up over the peg's top (read from the model), across, down the peg."""
    task, env = BUILTIN_TASKS["nut_assembly_square"], envs["nut_assembly_square"]
    _, info = env.reset(seed=0)
    scene = info["scene"]
    rs = env._env
    peg = rs.sim.model.body_geomadr[rs.peg1_body_id]
    peg_top = rs.sim.data.geom_xpos[peg][2] + rs.sim.model.geom_size[peg][2]
    assert scene.measures["clearance_z"] == pytest.approx(peg_top + 0.04)  # the nut's bottom 3 cm over it
    goal, h = scene.position("goal"), scene.measures["clearance_z"]

    def nut(x, y, z):
        objects = {**scene.objects, "nut": (x, y, z), "gripper": (x + 0.05, y, z + 0.01)}
        return replace(scene, objects=objects, grasped=True, gripper_closed=True)

    table = nut(goal[0] - 0.3, goal[1], 0.83)
    # lifting the grasped nut 10 cm, 30 cm from the peg: progress; along the straight line it is
    # 0.7 cm farther, no progress (the straight line runs into the peg's foot)
    assert judge_transition(task, Transition(table, nut(goal[0] - 0.3, goal[1], 0.93)))[0] == 1
    straight = [replace(s, measures={}) for s in (table, nut(goal[0] - 0.3, goal[1], 0.93))]
    assert judge_transition(task, Transition(*straight)) == (0, "transport: nut 0.7 cm no progress toward goal")
    over = nut(goal[0], goal[1], h)
    assert judge_transition(task, Transition(over, nut(goal[0], goal[1], h - 0.05)))[0] == 1  # down the peg
    beside = nut(goal[0] - 0.04, goal[1], h)
    assert judge_transition(task, Transition(beside, nut(goal[0] - 0.04, goal[1], h - 0.05)))[0] == -1


@pytest.mark.parametrize("seed, rules", [(0, {}), (1, {}), (2, {}), (3, {"from_above": True})])
def test_scripted_stack_is_good_in_every_phase(long_env, seed, rules):
    """Grasp cubeA, up over cubeB, across, down onto it, release: solved, no bad verdict on the way
    (also with the approach judged from above: the solver comes down over cubeA, fingers open)."""
    from lafite_core.experiments.judge_bench import ScriptedSolver, solver_options

    task = BUILTIN_TASKS["stack"].with_rules(rules)
    teacher = Recording(task)
    options, horizon = solver_options(task)
    total, solved, scores = run_policy(
        long_env("stack", horizon), ScriptedSolver(task, **options), horizon, teacher, seed=seed
    )
    assert solved and "task solved" in teacher.seen[-1][2], teacher.seen
    assert min(scores) >= 0, [t for t in teacher.seen if t[1] < 0]
    for phase in ("approach", "grasp", "transport", "place"):
        assert any(p == phase and score == 1 for p, score, _ in teacher.seen), (phase, teacher.seen)


class _Scripted:
    """A stand-in env that replays a list of scenes (for the feedback loop, no physics)."""

    def __init__(self, task, scenes):
        self.task, self.scenes, self.i = task, scenes, 0

    def reset(self, seed=None):
        self.i = 0
        return None, {"scene": self.scenes[0]}

    def step(self, action):
        self.i += 1
        return None, 0.0, False, self.i == len(self.scenes) - 1, {"scene": self.scenes[self.i]}


def test_carry_farming_pays_nothing_under_default_reference():
    """Lift the held can 3 cm in 4 steps, lower it 0.5 cm per 4 steps back, again: anchored, it nets nothing."""
    task = BUILTIN_TASKS["pick_place_can"]
    zs = [0.90]
    for _ in range(6):
        zs += [zs[-1] + 0.03 * (i + 1) / 4 for i in range(4)]
        top = zs[-1]
        zs += [top - 0.005 * (i + 1) / 4 for i in range(24)]
    scenes = [_can((0.09, -0.05, z)) for z in zs]
    farmed, _, _ = run_policy(_Scripted(task, scenes), lambda s: np.zeros(4), len(scenes), RuleOracle(task))
    paper, _, _ = run_policy(
        _Scripted(task, scenes), lambda s: np.zeros(4), len(scenes), RuleOracle(task), reference="since_last_query"
    )
    assert farmed <= 0 < paper, (farmed, paper)


def _at_can(gripper, can=(0.0, 0.0, 0.86), top=0.90, opening=0.08):
    objects = {"gripper": gripper, "can": can, "goal": (0.2, 0.4, 0.96)}
    return SceneState(objects=objects, gripper_opening=opening, measures={"clearance_z": 0.96, "can_top_z": top})


def test_can_is_approached_from_above_fingers_open_and_knocking_it_over_is_bad():
    task = BUILTIN_TASKS["pick_place_can"]
    beside_high, beside_low = _at_can((0.04, 0.0, 0.90)), _at_can((0.04, 0.0, 0.86))
    # coming down beside the can, below its top: bad (along the straight line: 1.7 cm closer, neutral)
    assert judge_transition(task, Transition(beside_high, beside_low)) == (
        -1,
        "approach: gripper 3.1 cm farther from can, from above with the fingers open",
    )
    assert judge_transition(task, Transition(*[replace(s, measures={}) for s in (beside_high, beside_low)]))[0] == 0
    # over it (3 cm above its top), then down around it with the fingers open: good
    above = _at_can((0.005, 0.0, 0.95))
    assert judge_transition(task, Transition(_at_can((0.05, 0.0, 0.95)), above))[0] == 1
    assert judge_transition(task, Transition(above, _at_can((0.005, 0.0, 0.905)))) == (
        1,
        "approach: gripper 4.5 cm closer to can, from above with the fingers open",
    )
    # down onto its lid with the fingers closed: bad; opening them there: good
    over, lid = _at_can((0.005, 0.0, 0.93), opening=0.01), _at_can((0.005, 0.0, 0.90), opening=0.01)
    assert judge_transition(task, Transition(over, lid))[0] == -1
    assert judge_transition(task, Transition(over, replace(lid, gripper_opening=0.08)))[0] == 1
    assert judge_transition(task, Transition(lid, replace(lid, gripper_opening=0.08)))[0] == 1
    # the can falls over (its top drops from 0.90 to 0.87): bad, whatever the gripper did
    fallen = _at_can((0.04, 0.0, 0.92), can=(0.02, 0.0, 0.845), top=0.87)
    assert judge_transition(task, Transition(beside_high, fallen)) == (-1, "knocked can over")
    # judged along the straight line (from_above: false), knocking it over is still bad
    assert judge_transition(task.with_rules({"from_above": False}), Transition(beside_high, fallen)) == (
        -1,
        "knocked can over",
    )


def _at_cube(gripper, opening=0.08):
    objects = {"gripper": gripper, "cubeA": (0.0, 0.0, 0.82), "cubeB": (-0.1, 0.0, 0.825), "goal": (-0.1, 0.0, 0.87)}
    return SceneState(objects=objects, gripper_opening=opening, measures={"clearance_z": 0.90})


def test_cube_approached_from_above_with_from_above():
    """``from_above: true`` on Stack: coming down beside cubeA to its height (where the policy
    pushes it) is no longer progress; coming down over it is, as on PickPlaceCan."""
    straight, above = BUILTIN_TASKS["stack"], BUILTIN_TASKS["stack"].with_rules({"from_above": True})
    high, low = _at_cube((0.06, 0.0, 0.92)), _at_cube((0.06, 0.0, 0.84))
    assert judge_transition(straight, Transition(high, low)) == (1, "approach: gripper 5.3 cm closer to cubeA")
    assert judge_transition(above, Transition(high, low)) == (
        0,
        "approach: gripper 1.1 cm no progress toward cubeA, from above with the fingers open",
    )
    over = _at_cube((0.005, 0.0, 0.87))
    assert judge_transition(above, Transition(_at_cube((0.06, 0.0, 0.87)), over))[0] == 1
    assert judge_transition(above, Transition(over, _at_cube((0.005, 0.0, 0.83))))[0] == 1
    assert judge_transition(above, Transition(over, _at_cube((0.005, 0.0, 0.85), opening=0.01)))[0] == -1
    # the scene text states the way from above, and the text-only judge reads the oracle's verdicts off it
    from lafite_core.feedback.describe import describe_transition
    from lafite_rule_oracle import TextRulesJudge

    motions = [Transition(high, low), Transition(over, _at_cube((0.005, 0.0, 0.83))), Transition(low, high)]
    queries = [Query(i, 4, "stack", tr, describe_transition(above, tr), "approach") for i, tr in enumerate(motions)]
    assert all("way in to cubeA (from above" in q.scene_text for q in queries)
    oracle = [v.score for v in RuleOracle(above).judge(queries)]
    assert [v.score for v in TextRulesJudge(above).judge(queries)] == oracle == [0, 1, 0]
    with pytest.raises(ValueError, match=r"task 'door' does not know the top of its 'handle'.*\['lift'"):
        BUILTIN_TASKS["door"].with_rules({"from_above": True})
    with pytest.raises(ValueError, match="task 'door' does not know the top"):  # rules handed to the oracle too
        RuleOracle(BUILTIN_TASKS["door"], Thresholds(from_above=True))


def test_judge_bench_solver_solves_pick_place_can():
    from lafite_core.experiments.judge_bench import collect, label
    from lafite_core.feedback.describe import describe_transition

    task = BUILTIN_TASKS["pick_place_can"]
    rows = label(task, collect(task, 1, 0), RuleOracle(task), describe_transition)  # one scripted episode
    assert rows[-1]["after"]["success"], rows[-1]["reason"]
    assert {r["phase"] for r in rows} >= {"approach", "grasp", "transport"}
    assert all(r["oracle"] >= 0 for r in rows), [r["reason"] for r in rows if r["oracle"] < 0]


def test_close_xy_judges_where_the_fingers_close():
    lift = BUILTIN_TASKS["lift"]

    def at(dx, opening, grasped=False):
        return SceneState(
            objects={"gripper": (dx, 0.0, 0.83), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)},
            gripper_opening=opening,
            gripper_closed=opening < 0.07,
            grasped=grasped,
        )

    th = Thresholds(close_xy=0.02)
    beside = judge_transition(lift, Transition(at(0.04, 0.08), at(0.025, 0.04)), th)
    assert beside == (-1, "grasp: closed the fingers 2.5 cm off cube's axis")
    # on the axis the other rules judge it: inside near closing is +1 (and reopening -1), outside
    # it the approach rule (closing outside near paid +1 in a first version: reopening there is free)
    around = judge_transition(lift, Transition(at(0.04, 0.08), at(0.01, 0.045)), th)
    assert around == judge_transition(lift, Transition(at(0.04, 0.08), at(0.01, 0.045)))
    assert around == (1, "approach: gripper 3.0 cm closer to cube")
    high = SceneState(objects={**at(0.0, 0.04).objects, "gripper": (0.0, 0.0, 0.875)}, gripper_opening=0.04)
    start = SceneState(objects={**high.objects, "gripper": (0.0, 0.0, 0.88)}, gripper_opening=0.08)
    assert judge_transition(lift, Transition(start, high), th)[1].startswith("approach:")  # 4.5 cm above: not paid
    assert judge_transition(lift, Transition(at(0.04, 0.08), at(0.005, 0.04, grasped=True)), th)[1] == "grasped cube"
    far = judge_transition(lift, Transition(at(0.1, 0.08), at(0.09, 0.04)), th)  # beyond CLOSE_NEAR: not judged
    assert far[1].startswith("approach:")
    # off by default
    assert "closed the fingers" not in judge_transition(lift, Transition(at(0.04, 0.08), at(0.025, 0.04)))[1]


def test_grasp_xy_does_not_pay_a_grasp_at_the_edge():
    """Stack's SAC pinched cubeA's edge 2 cm off its axis and lost the grasp: with ``grasp_xy`` such
    a grasp is 0, one on the axis +1; the scene text states the offset and the text judge agrees."""
    from lafite_core.feedback.describe import describe_transition
    from lafite_rule_oracle import TextRulesJudge

    stack = BUILTIN_TASKS["stack"]
    cube_b, goal = (0.1, 0.1, 0.825), (0.1, 0.1, 0.87)

    def at(dx, opening, grasped=False):
        objects = {"gripper": (dx, 0.0, 0.835), "cubeA": (0.0, 0.0, 0.82), "cubeB": cube_b, "goal": goal}
        return SceneState(objects=objects, gripper_opening=opening, gripper_closed=opening < 0.07, grasped=grasped)

    edge = Transition(at(0.022, 0.03), at(0.02, 0.019, grasped=True))
    centre = Transition(at(0.007, 0.06), at(0.005, 0.045, grasped=True))
    judged = stack.with_rules({"grasp_xy": 0.015})
    assert judge_transition(judged, edge) == (0, "grasp: grasped cubeA 2.0 cm off its axis (an edge)")
    assert judge_transition(judged, centre) == (1, "grasped cubeA")
    assert judge_transition(stack, edge) == (1, "grasped cubeA")  # off by default
    text = describe_transition(judged, edge)
    assert "- grasped 2.00000 cm off cubeA's vertical axis" in text
    assert "off its vertical axis" not in describe_transition(stack, edge)  # the text is unchanged without it
    assert "unless it was grasped more than 1.5 cm off its vertical axis: cannot tell" in judged.prompt("evaluator")
    queries = [Query(i, 4, "stack", t, describe_transition(judged, t), "grasp") for i, t in enumerate((edge, centre))]
    assert [v.score for v in TextRulesJudge(judged).judge(queries)] == [0, 1]
    # carried under the anchored reference (the reference stays before the grasp): still 0
    lifted = SceneState(
        objects={**edge.after.objects, "gripper": (0.02, 0.0, 0.885), "cubeA": (0.0, 0.0, 0.87)},
        gripper_opening=0.019,
        gripper_closed=True,
        grasped=True,
    )
    assert judge_transition(judged, Transition(edge.before, lifted))[0] == 0
    with pytest.raises(ValueError, match="grasp_xy"):
        stack.with_rules({"grasp_xy": -0.01})
    with pytest.raises(ValueError, match=r"grasp_xy: task 'door' does not grasp its 'handle' around a vertical axis"):
        BUILTIN_TASKS["door"].with_rules({"grasp_xy": 0.015})


def test_events_once_pays_each_good_event_once_per_episode():
    lift = BUILTIN_TASKS["lift"]

    def at(step, grasped):
        objects = {"gripper": (0.0, 0.0, 0.83), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.93)}
        return SceneState(objects=objects, gripper_opening=0.04, gripper_closed=True, grasped=grasped, step=step)

    def ask(oracle, env, step, ep_step, grasped_before, grasped_after):
        tr = Transition(at(ep_step - 4, grasped_before), at(ep_step, grasped_after))
        return [(v.score, v.text) for v in oracle.judge([Query(env, step, "lift", tr, "")])][0]

    once = RuleOracle.from_options(lift, {"events_once": True})
    assert ask(once, 0, 10, 8, False, True) == (1, "good move (grasped cube)")
    assert ask(once, 0, 14, 12, True, False) == (-1, "bad move (lost the grasp of cube)")  # bad events always count
    assert ask(once, 0, 18, 16, False, True) == (0, "neutral (grasped cube again (paid once per episode))")
    assert ask(once, 1, 18, 16, False, True)[0] == 1  # another env, its own episode
    saved = once.state_dict()
    assert ask(once, 0, 30, 4, False, True)[0] == 1  # env 0's next episode (it started at step 26)
    resumed = RuleOracle.from_options(lift, {"events_once": True})
    resumed.load_state_dict(saved)  # a resumed run remembers what this episode already paid
    assert ask(resumed, 0, 22, 20, False, True)[0] == 0
    # off by default: every grasp pays
    plain = RuleOracle(lift)
    assert [ask(plain, 0, s, s - 2, False, True)[0] for s in (10, 18)] == [1, 1]
