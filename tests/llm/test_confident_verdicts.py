"""Verdicts from imperfect LLMs: log-probability confidence with abstention, and worked examples."""

import math

import pytest
from openai_server import FakeOpenAI
from test_llm import LIFT, query

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.sources import SourceContext, TeacherUnavailable
from lafite_core.feedback.verdicts import answer_probabilities, parse_verdict
from lafite_core.llm import LLMOptions, LLMTeacher, make_llm_teacher
from lafite_core.llm.examples import draw_examples, load_examples
from lafite_core.plugins import collect_registry, make_plugin_manager


@pytest.fixture
def server():
    s = FakeOpenAI(models=["judge"])
    yield s
    s.close()


def teacher(server, **opts):
    base = {"base_url": server.base_url, "tools": "none", "timeout_s": 2.0, "retries": 0, "verdict": "logprobs"}
    options = LLMOptions.from_dict("feedback.options", {**base, **opts})
    return LLMTeacher(LIFT, options, {}, parse_verdict, "llm_openai", "http://unused")


def first_token(good, bad, chosen="good"):
    """One answer token: the chosen word and both alternatives with the given log-probabilities."""
    alts = {"good": good, "bad": bad, "The": -6.0}
    return [(chosen, alts[chosen], alts), (" move", -0.01, {" move": -0.01})]


def test_chat_and_legacy_formats():
    chat = {
        "content": [
            {"token": t, "logprob": lp, "top_logprobs": [{"token": t, "logprob": lp}]}
            for t, lp in [("**", -0.1), ("Bad", -0.2), (" move", -0.01)]
        ]
    }
    chat["content"][1]["top_logprobs"].append({"token": " good", "logprob": -1.8})
    good, bad, pos = answer_probabilities(chat)
    assert pos == 1 and bad == pytest.approx(0.8187, abs=1e-4) and good == pytest.approx(0.1653, abs=1e-4)
    legacy = {
        "tokens": ["It", " was", " good"],
        "token_logprobs": [-0.1, -0.2, -0.5],
        "top_logprobs": [{"It": -0.1}, {" was": -0.2}, {" good": -0.5, " bad": -1.2, " a": -3.0}],
    }
    good, bad, pos = answer_probabilities(legacy)
    assert pos == 2 and good == pytest.approx(0.6065, abs=1e-4) and bad == pytest.approx(0.3012, abs=1e-4)
    assert answer_probabilities(None) is None and answer_probabilities({}) is None
    assert answer_probabilities({"content": [{"token": "maybe", "logprob": 0.0, "top_logprobs": []}]}) is None


@pytest.mark.parametrize(
    "good,bad,chosen,score",
    [
        (-0.1, -2.4, "good", 1),
        (-2.4, -0.1, "bad", -1),
        (-0.6, -0.8, "good", 0),
        (-0.8, -0.6, "bad", 0),
        (-1.0, -1.4, "good", 0),
    ],
)
def test_margin_decides_and_abstains(server, good, bad, chosen, score):
    server.behaviours.append(("logprobs", f"{chosen} move", first_token(good, bad, chosen)))
    t = teacher(server, min_margin=0.2)
    (v,) = t.judge([query()])
    t.close()
    assert v.score == score and v.error is None
    g, b = math.exp(good), math.exp(bad)
    assert v.info["p_good"] == pytest.approx(g / (g + b), abs=1e-4)
    assert v.info["p_bad"] == pytest.approx(b / (g + b), abs=1e-4)
    assert v.info["margin"] == pytest.approx((g - b) / (g + b), abs=1e-4)
    assert v.info["answer_mass"] == pytest.approx(g + b, abs=1e-4)
    body = server.requests[0]
    assert body["logprobs"] is True and body["top_logprobs"] == 20


def test_answers_whose_probabilities_underflow_abstain_with_the_reason(server):
    server.behaviours.append(("logprobs", "good move", first_token(-9999.0, -9999.0, "good")))  # vLLM's masked tokens
    t = teacher(server)
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 0 and "'good' and 'bad' tokens both have probability 0" in v.error


def test_an_answer_missing_from_the_alternatives_is_bounded_by_the_least_likely_listed():
    # llama.cpp's pre-grammar alternatives for a constrained "good move": no "bad" among them
    alts = [{"token": t, "logprob": lp} for t, lp in [("A", -2.19), ("The", -2.5), ("Good", -3.49), ("good", -7.46)]]
    good, bad, pos = answer_probabilities({"content": [{"token": "good", "logprob": -7.46, "top_logprobs": alts}]})
    assert (
        pos == 0 and good == pytest.approx(math.exp(-3.49) + math.exp(-7.46)) and bad == pytest.approx(math.exp(-7.46))
    )


def test_text_verdict_ignores_probabilities_and_asks_for_none(server):
    server.behaviours.append(("logprobs", "bad move", first_token(-0.1, -2.4, "good")))
    t = teacher(server, verdict="text")
    (v,) = t.judge([query()])
    t.close()
    assert v.score == -1 and "p_good" not in v.info and "logprobs" not in server.requests[0]


def test_a_server_without_logprobs_is_a_start_up_error(server):
    t = teacher(server)  # the fake server's plain replies carry no logprobs
    with pytest.raises(TeacherUnavailable, match="the server returned no log-probabilities; verdict: logprobs needs"):
        t.check(query())
    (v,) = t.judge([query()])  # with the check switched off: counted errors, never silent zeros
    t.close()
    assert v.score == 0 and "no log-probabilities" in v.error


@pytest.mark.parametrize(
    "options,message",
    [
        ({"verdict": "probs"}, "feedback.options.verdict: expected one of ['text', 'logprobs'], received 'probs'"),
        ({"min_margin": 1.5}, "feedback.options.min_margin: must be in [0, 1], received 1.5"),
        ({"top_logprobs": 0}, "feedback.options.top_logprobs: must be in [1, 20], received 0"),
        ({"examples": -1}, "feedback.options.examples: must be >= 0, received -1"),
    ],
)
def test_option_errors(options, message):
    with pytest.raises(ValueError) as exc:
        LLMOptions.from_dict("feedback.options", options)
    assert str(exc.value) == message


def ctx(seed=0):
    pm = make_plugin_manager()
    reg = collect_registry(pm)
    return SourceContext(sources=dict(reg.sources), describe=describe_transition, seed=seed)


def test_worked_examples_in_the_static_prompt(server):
    t = make_llm_teacher(
        LLMTeacher,
        "llm_openai",
        "http://unused",
        LIFT,
        {"base_url": server.base_url, "tools": "none", "examples": 6},
        ctx(),
    )
    server.behaviours.extend([("reply", "good move"), ("reply", "bad move")])
    t.judge([query(0), query(1, z=0.97)])
    t.close()
    system = [r["messages"][0]["content"] for r in server.requests]
    assert system[0] == system[1]  # every request shares the examples: one cacheable prefix
    assert system[0].count("\nAnswer: ") == 6 and "Example 6:" in system[0]
    for phrase in (
        "Answer: good move (approach: gripper",
        "Answer: bad move (approach: gripper",
        "Answer: good move (grasp: closed the gripper at cube)",
        "Answer: bad move (lift: cube",
    ):
        assert phrase in system[0], phrase
    assert system[0].index("motion evaluator") < system[0].index("Example 1:")


def test_examples_follow_the_seed_and_every_task_has_all_phases():
    for name, task in BUILTIN_TASKS.items():
        oracle = ctx().sources["rule_oracle"](task, {}, None)
        a = draw_examples(task, 6, oracle.judge, describe_transition, seed=0)
        assert [e["answer"] for e in a] == ["good move", "bad move"] * 3, name
        assert a == draw_examples(task, 6, oracle.judge, describe_transition, seed=0)
        assert a != draw_examples(task, 6, oracle.judge, describe_transition, seed=1)


def test_your_own_examples_file(server, tmp_path):
    path = tmp_path / "examples.yaml"
    path.write_text(
        "- {scene: 'Gripper moved 3 cm toward the cube.', answer: good move, reason: closer}\n"
        "- {scene: 'Gripper opened at the cube.', answer: bad move}\n"
    )
    t = make_llm_teacher(
        LLMTeacher,
        "llm_openai",
        "http://unused",
        LIFT,
        {"base_url": server.base_url, "examples_file": str(path), "examples": 1},
        ctx(),
    )
    assert "Gripper moved 3 cm toward the cube.\nAnswer: good move (closer)" in t.system_prompt
    assert "Gripper opened" not in t.system_prompt  # examples: 1 keeps the first
    t.close()
    path.write_text("- {scene: x, answer: maybe}\n")
    with pytest.raises(ValueError, match=r"item 0: answer must be 'good move' or 'bad move', received 'maybe'"):
        load_examples(path)
    with pytest.raises(ValueError, match=r"examples_file: file '.*nope.yaml' not found"):
        load_examples(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "logprobs",
    [
        {"content": [{"token": "maybe", "logprob": -0.1, "top_logprobs": [{"token": "perhaps", "logprob": -1}]}]},
        {"content": "garbage"},
        {"tokens": None},
    ],
)
def test_malformed_logprobs_are_a_counted_error_not_a_guess(server, logprobs):
    server.behaviours.append(("raw_logprobs", "good move", logprobs))
    t = teacher(server)
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 0 and v.error.startswith("no token of the answer starts 'good' or 'bad'")
