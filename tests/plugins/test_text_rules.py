"""The text-only judge (``text_rules``): the oracle's rules read off the scene text alone, in process
and behind a loopback OpenAI-compatible server; the prompt and the text carry the thresholds."""

from __future__ import annotations

from dataclasses import replace

import pytest
from training.test_golden import BASE

from lafite_core.config import config_from_dict
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import read_jsonl
from lafite_core.training.train import train
from lafite_core.values import Query, SceneState, Transition
from lafite_rule_oracle import RuleOracle, TextRulesJudge
from lafite_rule_oracle.text_server import TextJudgeServer

LIFT = BUILTIN_TASKS["lift"]


def _scene(gripper, cube=(0.0, 0.0, 0.83), **kw) -> SceneState:
    return SceneState(objects={"gripper": gripper, "cube": cube, "goal": (0.0, 0.0, 0.9)}, **kw)


def test_move_changes_the_oracle_the_prompt_and_the_scene_text():
    tr = Transition(_scene((0.0, 0.0, 1.0)), _scene((0.0, 0.0, 0.99), step=4))  # 1 cm closer
    coarse, fine = LIFT, LIFT.with_rules({"move": 0.005})
    assert "more than 2.0 cm" in coarse.prompt("evaluator") and "more than 0.5 cm" in fine.prompt("evaluator")
    assert "0.5 cm" not in coarse.prompt("evaluator")
    assert "a move counts from 2.0 cm" in describe_transition(coarse, tr)
    assert "a move counts from 0.5 cm" in describe_transition(fine, tr)
    q = Query(0, 4, "lift", tr, describe_transition(fine, tr), "approach")
    assert [v.score for v in RuleOracle(fine).judge([q])] == [v.score for v in TextRulesJudge(fine).judge([q])] == [1]
    q = replace(q, scene_text=describe_transition(coarse, tr))
    assert (
        [v.score for v in RuleOracle(coarse).judge([q])] == [v.score for v in TextRulesJudge(coarse).judge([q])] == [0]
    )


def test_at_a_threshold_the_text_judge_gives_the_oracles_verdict():
    """Motions a few micrometres either side of the 2 cm (approach) and 1 cm (at the cube) thresholds,
    inside the 0.1 mm that the text once rounded to: the text judge and the oracle agree on each."""
    cases = []
    for start, threshold in (((0.0, 0.0, 1.1), 0.02), ((0.0, 0.0, 0.853), None)):
        for um in (-3, 3):
            for sign in (1, -1):
                step = sign * ((threshold or LIFT.rules.near_move or LIFT.rules.move) + um * 1e-6)
                cases.append(Transition(_scene(start), _scene((0.0, 0.0, start[2] - step), step=4)))
    queries = [Query(i, 4, "lift", tr, describe_transition(LIFT, tr), "approach") for i, tr in enumerate(cases)]
    oracle = [v.score for v in RuleOracle(LIFT).judge(queries)]
    assert oracle.count(0) == 4 and oracle.count(1) == 2 and oracle.count(-1) == 2
    assert [v.score for v in TextRulesJudge(LIFT).judge(queries)] == oracle


def test_the_text_judge_reads_the_text_not_the_scene_state():
    toward = Transition(_scene((0.0, 0.0, 1.03)), _scene((0.0, 0.0, 0.98), step=4))  # 5 cm closer: good
    away = Transition(toward.after, toward.before)  # bad
    judge = TextRulesJudge(LIFT)
    # the scene states say one thing, the text the other: the text decides
    crossed = [
        Query(0, 4, "lift", away, describe_transition(LIFT, toward), "approach"),
        Query(1, 4, "lift", toward, describe_transition(LIFT, away), "approach"),
    ]
    assert [v.score for v in judge.judge(crossed)] == [1, -1]
    assert [v.score for v in RuleOracle(LIFT).judge(crossed)] == [-1, 1]
    no_rules = judge.judge([replace(crossed[0], scene_text="Task: lift. The gripper moved 5 cm down.")])[0]
    assert no_rules.score == 0 and "no rule check" in (no_rules.error or "")


def test_text_judge_agrees_with_the_oracle_on_real_transitions(lift_transitions):
    judge = TextRulesJudge(LIFT)
    queries = [Query(i, r["step"], "lift", Transition(_scene((0, 0, 2.0)), _scene((0, 0, 2.0))), r["scene_text"],
                     r["phase"]) for i, r in enumerate(lift_transitions)]  # fmt: skip
    got = [v.score for v in judge.judge(queries)]
    want = [r["oracle"] for r in lift_transitions]
    decisive = [(g, w) for g, w in zip(got, want) if w != 0]
    assert len(decisive) >= 20 and {w for _, w in decisive} == {-1, 1}, decisive
    assert sum(g == w for g, w in decisive) >= 0.97 * len(decisive)


@pytest.fixture(scope="module")
def lift_transitions():
    from lafite_core.experiments.judge_bench import collect, label

    return label(LIFT, collect(LIFT, 6, seed=0), RuleOracle(LIFT), describe_transition)


def test_a_run_through_http_gives_the_in_process_verdicts_and_the_oracles(tmp_path):
    runs = {}
    with TextJudgeServer("lift", models=("gpt-4o-mini",)) as url:
        for name, feedback in [
            ("oracle", {"source": "rule_oracle"}),
            ("in_process", {"source": "text_rules"}),
            ("http", {"source": "llm_openai", "options": {"base_url": url, "model": "gpt-4o-mini", "tools": "native"}}),
        ]:
            train(config_from_dict({**BASE, "feedback": feedback}), tmp_path / name, progress=False)
            runs[name] = read_jsonl(tmp_path / name / "feedback.jsonl")
    scores = {name: [(r["step"], r["env"], r["score"]) for r in rows] for name, rows in runs.items()}
    assert scores["http"] == scores["in_process"] == scores["oracle"]  # the text carries the oracle's verdicts
    assert {s for _, _, s in scores["http"]} >= {1, 0}
    assert all(r["response"].startswith(("good move (", "bad move (", "cannot tell (")) for r in runs["http"])
    assert all(r["info"]["prompt_tokens"] > 0 and r["error"] is None for r in runs["http"])
