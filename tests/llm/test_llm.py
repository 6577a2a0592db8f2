"""The shared LLM machinery against a loopback server we control (faults included)."""

import time

import pytest
from openai_server import FakeOpenAI

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.tools import DISTANCE
from lafite_core.feedback.verdicts import parse_verdict
from lafite_core.llm import LLMOptions, LLMTeacher
from lafite_core.values import Query, SceneState, Transition

LIFT = BUILTIN_TASKS["lift"]


def query(i=0, z=0.95):
    a = SceneState(objects={"gripper": (0.0, 0.0, 1.0), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)})
    b = SceneState(objects={"gripper": (0.0, 0.0, z), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)}, step=4)
    tr = Transition(a, b)
    return Query(i, 4, "lift", tr, describe_transition(LIFT, tr), "approach")


@pytest.fixture
def server():
    s = FakeOpenAI()
    yield s
    s.close()


def teacher(server, **opts):
    base = {"base_url": server.base_url, "timeout_s": 1.0, "retries": 2, "backoff_s": 0.01, "max_backoff_s": 0.05}
    options = LLMOptions.from_dict("feedback.options", {**base, **opts})
    return LLMTeacher(LIFT, options, {"distance": DISTANCE}, parse_verdict, "llm_openai", "http://unused")


def test_good_and_bad_replies_and_accounting(server):
    t = teacher(server, tools="none", price_prompt_per_1k=0.5, price_completion_per_1k=1.0)
    server.behaviours.extend([("reply", "Good move."), ("reply", "This is not a good move")])
    v1, v2 = t.judge([query(0)]) + t.judge([query(1, z=0.96)])
    t.close()
    assert (v1.score, v2.score) == (1, -1)
    assert v1.info["prompt_tokens"] == 100 and v1.info["completion_tokens"] == 2
    assert v1.info["cost_usd"] == pytest.approx(100 / 1000 * 0.5 + 2 / 1000 * 1.0)
    assert v1.latency_s > 0 and v1.source == "llm_openai" and v1.text == "Good move."


def test_static_prompt_first_then_scene(server):
    t = teacher(server, tools="none")
    t.judge([query()])
    t.close()
    msgs = server.requests[0]["messages"]
    assert msgs[0]["role"] == "system" and msgs[0]["content"].startswith("You are the scene observer")
    assert "motion evaluator" in msgs[0]["content"] and "good move" in msgs[0]["content"]
    assert msgs[1]["content"].startswith("Task: Pick up the red cube")
    assert "(decreased by 5.0 cm)" in msgs[1]["content"]


def test_concurrent_queries_in_one_step(server):
    server.default = ("hang", 0.3)
    t = teacher(server, tools="none", concurrency=8, timeout_s=5.0)
    t0 = time.perf_counter()
    out = t.judge([query(i, z=0.95 - i * 0.001) for i in range(8)])
    elapsed = time.perf_counter() - t0
    t.close()
    assert [v.score for v in out] == [1] * 8
    assert elapsed < 8 * 0.3 * 0.75, f"8 queries of 0.3 s took {elapsed:.2f} s: not concurrent"


def test_submitted_batches_are_in_flight_together(server):
    """submit() (feedback.asynchronous) returns at once, and a second step's questions reach the
    server while the first step's answer is still on its way."""
    server.behaviours.extend([("hang", 5.0), ("reply", "bad move")])
    t = teacher(server, tools="none", timeout_s=10.0)
    first = t.submit([query(0)])

    def wait_for(n: int) -> None:
        deadline = time.monotonic() + 3.0
        while len(server.requests) < n and time.monotonic() < deadline:
            time.sleep(0.01)

    # the first question must reach the server (and take the hang) before the second is asked:
    # two submits in a row may arrive in either order, and the server hands out behaviours in
    # the order requests arrive
    wait_for(1)
    second = t.submit([query(1, z=0.96)])
    wait_for(2)
    assert len(server.requests) == 2 and not first.done()
    assert [v.score for v in second.result(timeout=10)] == [-1]
    assert [v.score for v in first.result(timeout=10)] == [1]
    assert t.judge([query(2, z=0.97)])[0].score == 1  # the synchronous call still works beside it
    t.close()
    assert not t._loop.is_running()


def test_cache_avoids_paying_twice(server):
    t = teacher(server, tools="none")
    a = t.judge([query()])[0]
    b = t.judge([query()])[0]
    t.close()
    assert len(server.requests) == 1 and a.score == b.score == 1 and b.info["cache_hits"] == 1
    t = teacher(server, tools="none", cache=False)
    t.judge([query()])
    t.judge([query()])
    t.close()
    assert len(server.requests) == 3


def test_cache_is_bounded_least_recently_used_first(server):
    t = teacher(server, tools="none", cache_size=2)
    for z in (0.95, 0.94, 0.95, 0.93):  # 0.95 is used again, so 0.94 is the one dropped
        t.judge([query(z=z)])
    assert len(t.state_dict()["cache"]) == 2 and len(server.requests) == 3
    t.judge([query(z=0.95)])
    assert len(server.requests) == 3  # still cached
    t.judge([query(z=0.94)])
    t.close()
    assert len(server.requests) == 4
    # resume.pt pickles the cache: loaded into a smaller one, the bound holds and the most
    # recently used responses are the ones kept
    resumed = teacher(server, tools="none", cache_size=1)
    resumed.load_state_dict(t.state_dict())
    assert len(resumed.state_dict()["cache"]) == 1
    assert resumed.judge([query(z=0.94)])[0].info["cache_hits"] == 1 and len(server.requests) == 4
    resumed.load_state_dict(t.state_dict())  # a second resume into a full cache
    assert len(resumed.state_dict()["cache"]) == 1
    resumed.close()


def test_judge_inside_a_running_event_loop(server):
    """As in a notebook: judge() is called synchronously while an asyncio loop runs."""
    import asyncio

    t = teacher(server, tools="none")

    async def notebook_cell():
        return t.judge([query(), query(1, z=1.05)])

    verdicts = asyncio.run(notebook_cell())
    assert [v.score for v in verdicts] == [1, 1] and not any(v.error for v in verdicts)
    assert len(server.requests) == 2
    t.close()


def test_cache_survives_resume_and_holds_no_key(server, monkeypatch):
    import pickle

    monkeypatch.setenv("LAFITE_TEST_KEY", "sk-test-secret")
    t = teacher(server, tools="none", api_key_env="LAFITE_TEST_KEY")
    t.judge([query()])
    state = pickle.loads(pickle.dumps(t.state_dict()))  # what resume.pt stores
    t.close()
    assert "sk-test-secret" not in repr(state) and state["counters"]["requests"] == 1
    resumed = teacher(server, tools="none", api_key_env="LAFITE_TEST_KEY")
    resumed.load_state_dict(state)
    v = resumed.judge([query()])[0]
    resumed.close()
    assert v.score == 1 and v.info["cache_hits"] == 1 and len(server.requests) == 1


def test_text_tool_protocol(server):
    server.behaviours.extend([("reply", "distance(gripper, cube)"), ("reply", "good move")])
    t = teacher(server, tools="text")
    v = t.judge([query()])[0]
    t.close()
    assert v.score == 1 and v.info["tool_calls"] == 1
    follow_up = server.requests[1]["messages"][-1]["content"]
    assert follow_up.startswith("distance(gripper, cube) = 0.1200")


def test_text_tool_bad_object_gets_error_back(server):
    server.behaviours.extend([("reply", "distance(gripper, sphere)"), ("reply", "bad move")])
    t = teacher(server, tools="text")
    v = t.judge([query()])[0]
    t.close()
    assert v.score == -1
    assert "error: unknown object 'sphere'" in server.requests[1]["messages"][-1]["content"]


def test_native_tool_calls_including_unknown_tool(server):
    server.behaviours.extend(
        [
            ("tool", "distance", '{"objectA": "gripper", "objectB": "cube"}'),
            ("tool", "teleport", "{}"),
            ("reply", "good move"),
        ]
    )
    t = teacher(server, tools="native", max_tool_rounds=3)
    v = t.judge([query()])[0]
    t.close()
    assert v.score == 1 and v.info["tool_calls"] == 2
    assert server.requests[0]["tools"][0]["function"]["name"] == "distance"
    tool_msgs = [m for m in server.requests[2]["messages"] if m["role"] == "tool"]
    assert tool_msgs[0]["content"] == "0.1200"
    assert "error: unknown tool 'teleport'; available tools are ['distance']" in tool_msgs[1]["content"]


def test_replies_of_shapes_no_parser_foresaw_cost_their_own_query_only(server):
    """One step's three questions: tool_calls that is not a list (that query's 0, with the reason),
    content sent as a list of text parts with usage not an object (read), and a tool call whose
    arguments come as an object rather than JSON text (answered)."""
    bad_calls = {"choices": [{"message": {"role": "assistant", "content": None, "tool_calls": "distance"}}]}
    parts = {"choices": [{"message": {"content": [{"type": "text", "text": "good move"}]}}], "usage": "n/a"}
    args = {"objectA": "gripper", "objectB": "cube"}
    server.behaviours.extend([("json", bad_calls), ("json", parts), ("tool", "distance", args), ("reply", "bad move")])
    t = teacher(server, tools="native", concurrency=1)  # one at a time: the behaviours in this order
    out = t.judge([query(0), query(1, z=0.96), query(2, z=0.97)])
    t.close()
    assert [v.score for v in out] == [0, 1, -1]
    assert "tool_calls must be a list of objects; received 'distance'" in out[0].error
    assert out[0].info["llm_errors"] == 1 and out[1].error is None and out[1].info["prompt_tokens"] == 0
    assert [m["content"] for m in server.requests[3]["messages"] if m["role"] == "tool"] == ["0.1400"]


def test_a_reply_without_a_message_is_not_cached(server):
    server.behaviours.extend([("empty",), ("reply", "good move")])
    t = teacher(server, tools="none", retries=0)
    first, second = t.judge([query()]) + t.judge([query()])  # the same question twice, temperature 0
    t.close()
    assert "no choices[0].message" in first.error and second.score == 1 and len(server.requests) == 2


def test_a_server_that_another_rescues_still_opens_its_breaker(server):
    dead = FakeOpenAI()
    dead.default = ("status", 503)
    options = {"base_url": [dead.base_url, server.base_url], "breaker_failures": 2, "cache": False}
    t = teacher(server, tools="none", retries=1, **options)
    out = [t.judge([query(i, z=0.95 - i * 0.001)])[0] for i in range(4)]
    t.close()
    dead.close()
    assert [v.score for v in out] == [1] * 4  # the live server answered every one
    assert len(dead.requests) == 2  # tried first twice, then left out while its breaker is open


def test_a_key_that_a_server_echoes_never_reaches_the_error(server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-echoed-secret-123")
    server.default = ("status", 401, {}, '{"error": "invalid key sk-echoed-secret-123"}')
    t = teacher(server, tools="none")
    (v,) = t.judge([query()])
    t.close()
    assert "HTTP 401" in v.error and "sk-echoed-secret-123" not in v.error and "***" in v.error


@pytest.mark.parametrize(
    "behaviour,error",
    [
        (("status", 500), "HTTP 500"),
        (("status", 400), "HTTP 400"),
        (("malformed",), "malformed JSON"),
        (("empty",), "no choices[0].message"),
        (("hang", 2.0), "timed out after 0.5 s"),
    ],
)
def test_failures_are_neutral_and_counted(server, behaviour, error):
    server.default = behaviour
    t = teacher(server, tools="none", timeout_s=0.5, retries=1)
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 0 and error in v.error and v.info["llm_errors"] == 1


def test_garbage_text_is_neutral_without_error(server):
    server.default = ("reply", "banana banana")
    t = teacher(server, tools="none")
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 0 and v.error is None and v.text == "banana banana"


def test_retries_429_honouring_retry_after_then_succeeds(server):
    server.behaviours.extend([("status", 429, {"Retry-After": "0.2"}), ("status", 503), ("reply", "good move")])
    t = teacher(server, tools="none", retries=3, max_backoff_s=1.0)
    t0 = time.perf_counter()
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 1 and len(server.requests) == 3 and time.perf_counter() - t0 >= 0.2
    assert t.counters["retries"] == 2


def test_circuit_breaker_opens_and_recovers(server):
    server.default = ("status", 500)
    t = teacher(server, tools="none", retries=0, breaker_failures=2, breaker_cooldown_s=0.3, cache=False)
    t.judge([query(0)])
    t.judge([query(1)])
    n = len(server.requests)
    (v,) = t.judge([query(2)])
    assert "circuit open" in v.error and len(server.requests) == n  # failed fast, no request sent
    server.default = ("reply", "good move")
    time.sleep(0.35)
    (v,) = t.judge([query(3)])
    t.close()
    assert v.score == 1 and v.error is None


def test_server_down_is_an_error_not_a_crash():
    options = LLMOptions.from_dict("o", {"base_url": "http://127.0.0.1:9/v1", "retries": 1, "backoff_s": 0.01})
    t = LLMTeacher(LIFT, options, {}, parse_verdict, "llm_openai", "")
    (v,) = t.judge([query()])
    t.close()
    assert v.score == 0 and "connection failed" in v.error


def test_constrained_answers(server):
    t = teacher(server, tools="none", constrain="grammar")
    t.judge([query()])
    t.close()
    assert server.requests[0]["grammar"] == 'root ::= "good move" | "bad move"'
    from lafite_vllm import make_source

    t = make_source(LIFT, {"base_url": server.base_url, "tools": "none"})
    server.behaviours.append(("reply", "good move"))
    (v,) = t.judge([query()])
    t.close()
    assert server.requests[1]["structured_outputs"] == {"choice": ["good move", "bad move"]}
    assert v.score == 1 and "unconstrained_replies" not in v.info


@pytest.mark.parametrize(
    "options,message",
    [
        ({"api_key": "sk-x"}, "feedback.options.api_key: keys are never read from configs"),
        ({"tools": "sometimes"}, "feedback.options.tools: expected one of ['native', 'text', 'none']"),
        ({"concurrency": 0}, "feedback.options.concurrency: must be >= 1, received 0"),
        ({"timeout_s": "fast"}, "feedback.options.timeout_s: expected float, received 'fast'"),
        ({"modle": "x"}, "feedback.options: unknown option 'modle'"),
        ({"base_url": "127.0.0.1:8080/v1"}, "feedback.options.base_url: expected an http:// or https:// URL such as"),
        ({"key_file": "/nonexistent/key"}, "feedback.options.key_file: '/nonexistent/key' does not exist"),
    ],
)
def test_option_errors(options, message, monkeypatch):
    from lafite_openai import make_source

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(ValueError) as exc:
        make_source(LIFT, options)
    assert message in str(exc.value)


def test_key_from_env_or_file_and_base_url_from_env(server, tmp_path, monkeypatch):
    from lafite_openai import make_source

    monkeypatch.setenv("OPENAI_BASE_URL", server.base_url)
    monkeypatch.setenv("OPENAI_API_KEY", "sk-env-123")
    t = make_source(LIFT, {"tools": "none"})
    t.judge([query()])
    t.close()
    assert server.headers[-1]["Authorization"] == "Bearer sk-env-123"
    monkeypatch.delenv("OPENAI_API_KEY")
    key = tmp_path / "key"
    key.write_text("sk-file-456\n")
    t = make_source(LIFT, {"tools": "none", "key_file": str(key), "cache": False})
    t.judge([query()])
    t.close()
    assert server.headers[-1]["Authorization"] == "Bearer sk-file-456"


@pytest.mark.parametrize(
    "replies,samples,min_agreement,score",
    [
        (["good move", "good move", "bad move"], 3, 0.5, 1),
        (["bad move", "bad move", "good move"], 3, 0.5, -1),
        (["good move", "bad move"], 2, 0.5, 0),  # a tie abstains
        (["good move", "good move", "bad move"], 3, 0.8, 0),  # 2/3 agree: below min_agreement
        (["good move", "I cannot tell", "I cannot tell"], 3, 0.3, 1),
    ],
)
def test_self_consistency_majority_and_abstention(server, replies, samples, min_agreement, score):
    server.behaviours.extend(("reply", r) for r in replies)
    t = teacher(server, tools="none", temperature=0.7, samples=samples, min_agreement=min_agreement)
    v = t.judge([query()])[0]
    t.close()
    assert len(server.requests) == samples and v.score == score
    assert sorted(v.info["samples"]) == sorted(parse_verdict(r).score for r in replies)
    assert v.info["prompt_tokens"] == 100 * samples and v.error is None


def test_self_consistency_uses_the_apis_n_where_the_server_supports_it():
    server = FakeOpenAI(supports_n=True)
    try:
        server.behaviours.extend(("reply", r) for r in ["good move", "bad move", "good move"] * 2)
        t = teacher(server, tools="none", temperature=0.7, samples=3)
        v1, v2 = t.judge([query(0)]) + t.judge([query(1, z=0.96)])
        t.close()
        assert len(server.requests) == 2 and all(r["n"] == 3 for r in server.requests)
        assert v1.score == v2.score == 1 and sorted(v1.info["samples"]) == [-1, 1, 1]
        assert v1.info["prompt_tokens"] == 100 and v1.info["completion_tokens"] == 6
    finally:
        server.close()


def test_self_consistency_falls_back_to_separate_requests(server):
    # the server ignores n (one choice back) the first time; later queries go one request per sample
    t = teacher(server, tools="none", temperature=0.7, samples=3)
    t.judge([query(0)])
    t.judge([query(1, z=0.96)])
    t.close()
    assert [r.get("n") for r in server.requests] == [3, None, None, None, None, None]
    refused = FakeOpenAI(default=("status", 400))
    try:
        t = teacher(refused, tools="none", temperature=0.7, samples=3, retries=0)
        v = t.judge([query()])[0]
        t.close()
        assert [r.get("n") for r in refused.requests] == [3, None, None, None] and v.score == 0
        assert v.error and "HTTP 400" in v.error
    finally:
        refused.close()
    # a request with n that merely failed (a 503) says nothing about n: the next query asks with n again
    flaky = FakeOpenAI(supports_n=True)
    try:
        flaky.behaviours.extend([("status", 503)] + [("reply", "good move")] * 6)
        t = teacher(flaky, tools="none", temperature=0.7, samples=3, retries=0)
        t.judge([query(0)])
        t.judge([query(1, z=0.96)])
        t.close()
        assert [r.get("n") for r in flaky.requests] == [3, None, None, None, 3]
    finally:
        flaky.close()


def test_self_consistency_needs_temperature():
    with pytest.raises(ValueError, match=r"feedback.options.samples: 3 samples at temperature 0.0 would all agree"):
        LLMOptions.from_dict("feedback.options", {"samples": 3})


def test_tool_descriptions_ending_in_a_full_stop_are_not_doubled():
    from lafite_core.feedback.tools import DISTANCE
    from lafite_core.llm.protocol import ToolProtocol

    text = ToolProtocol("text", {"distance": DISTANCE}).instructions("cube")
    assert DISTANCE.description.endswith(".") and ".." not in text
    assert "distance(objectA, objectB): Euclidean distance in metres" in text and "cube). To use one" in text
