"""The browser teacher: its JSON API over real loopback HTTP, and its page in a real headless Chromium.

The questions carry real camera frames of a robosuite Lift scene; the answers come over HTTP
(as the page sends them) or from Chromium driven by Selenium (clicks and keys).
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import types
import urllib.error
import urllib.request
from typing import Any

import numpy as np
import pytest
from conftest import lafite, sets

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import read_jsonl
from lafite_core.feedback.sources import StopTraining
from lafite_core.values import Query, Transition, Verdict
from lafite_web_human import WebOptions, WebTeacher, make_source
from lafite_web_human import server as web_server

LIFT = BUILTIN_TASKS["lift"]


@pytest.fixture(scope="module")
def clip():
    """Scenes, real 128 x 128 camera frames and actions of 6 steps of a Lift episode (the gripper moves down)."""
    from lafite_core.envs.panda_env import PandaTaskEnv

    env = PandaTaskEnv("lift", render_mode="rgb_array", width=128, height=128)
    _, info = env.reset(seed=0)
    scenes, frames, actions = [info["scene"]], [env.render()], []
    for _ in range(6):
        a = np.array([0.4, 0.0, -0.8, -1.0], dtype=np.float32)
        _, _, _, _, info = env.step(a)
        scenes.append(info["scene"])
        frames.append(env.render())
        actions.append(tuple(float(x) for x in a))
    env.close()
    return scenes, frames, actions


def make_query(clip, env: int = 0, step: int = 5) -> Query:
    scenes, frames, actions = clip
    tr = Transition(scenes[0], scenes[-1], tuple(actions), scenes[-2], frames=tuple(frames))
    return Query(env, step, "lift", tr, describe_transition(LIFT, tr), LIFT.phase(scenes[0]))


@pytest.fixture
def teacher():
    """``teacher(**options)``: a WebTeacher on a free loopback port, closed after the test."""
    made: list[WebTeacher] = []

    def make(advise: bool = False, **options: Any) -> WebTeacher:
        t = WebTeacher(LIFT, WebOptions(port=0, **options), out=io.StringIO(), advise=advise)
        made.append(t)
        return t

    yield make
    for t in made:
        t.close()


class Judging:
    """``teacher.judge(queries)`` in a thread: training, waiting for the page."""

    def __init__(self, teacher: WebTeacher, queries: list[Query]) -> None:
        self.result: list[Verdict | None] | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(teacher, queries), daemon=True)
        self.thread.start()

    def _run(self, teacher: WebTeacher, queries: list[Query]) -> None:
        try:
            self.result = teacher.judge(queries)
        except BaseException as exc:
            self.error = exc

    def wait(self, timeout: float = 30.0) -> list[Verdict | None]:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "judge() is still waiting"
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result


def request(t: WebTeacher, path: str, body: Any = None, ctype: str = "application/json", host: str | None = None):
    """``(status, headers, bytes)`` of a GET (``body is None``) or POST to the teacher's server."""
    data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    req = urllib.request.Request(t.url.rstrip("/") + path, data=data, method="GET" if body is None else "POST")
    if body is not None:
        req.add_header("Content-Type", ctype)
    if host is not None:
        req.add_header("Host", host)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as err:
        return err.code, err.headers, err.read()


def state(t: WebTeacher) -> dict[str, Any]:
    status, _, raw = request(t, "/api/state?since=-1")
    assert status == 200
    return json.loads(raw)


def post(t: WebTeacher, path: str, body: Any) -> tuple[int, dict[str, Any]]:
    status, _, raw = request(t, path, body)
    return status, json.loads(raw)


def open_question(t: WebTeacher, timeout: float = 20.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = state(t)
        if s["query"] is not None:
            return s
        time.sleep(0.05)
    raise AssertionError("no question appeared on the page")


def decode_png(raw: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(raw)).convert("RGB"))


def test_a_question_shows_its_clip_and_scene_text_and_an_answer_resolves_it(teacher, clip):
    t = teacher(timeout_s=30)
    q = make_query(clip)
    status, headers, page = request(t, "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b'<img id="clip"' in page and b"Good move" in page

    judging = Judging(t, [q])
    s = open_question(t)
    shown = s["query"]
    assert shown["scene_text"] == q.scene_text
    assert (shown["env"], shown["run_step"], shown["episode_step"], shown["phase"]) == (0, 6, 6, q.phase)
    assert (shown["frames"], shown["width"], shown["height"]) == (7, 128, 128)
    assert s["keys"] == {"good": "g", "bad": "b", "skip": " ", "pause": "p", "quit": "q"}
    assert 29 < shown["remaining_s"] <= 30 and s["task"]["name"] == "lift"
    for i, frame in enumerate(q.transition.frames):  # the clip is the real frames, oldest first, losslessly
        status, headers, raw = request(t, f"/api/frame/{s['token']}/{shown['id']}/{i}.png")
        assert status == 200 and headers["Content-Type"] == "image/png"
        assert np.array_equal(decode_png(raw), frame)
    assert request(t, f"/api/frame/{s['token']}/{shown['id']}/7.png")[0] == 404
    assert request(t, f"/api/frame/0000/{shown['id']}/0.png")[0] == 404  # another run's token

    time.sleep(0.3)
    assert post(t, "/api/answer", {"id": shown["id"], "action": "good", "via": "click"})[0] == 200
    (v,) = judging.wait()
    assert v is not None and (v.score, v.text, v.source) == (1, "good move", "web_human")
    assert 0.3 <= v.info["reaction_s"] < 10 and v.latency_s == pytest.approx(v.info["reaction_s"], abs=1e-3)
    assert (v.info["key"], v.info["via"]) == ("g", "click")
    after = state(t)
    assert after["query"] is None and after["tally"] == {"good": 1, "bad": 0, "skip": 0, "timeout": 0}
    assert after["last"] == {"id": shown["id"], "text": "good move"}
    status, body = post(t, "/api/answer", {"id": shown["id"], "action": "bad"})
    assert status == 409 and "is not open" in body["error"]

    # only env 0 is asked (the default `envs`); the query about env 1 is not asked (None)
    judging = Judging(t, [make_query(clip, env=1), make_query(clip, env=0)])
    s = open_question(t)
    assert s["query"]["env"] == 0 and s["query"]["id"] == shown["id"] + 1
    assert post(t, "/api/answer", {"id": s["query"]["id"], "action": "bad", "via": "key"})[0] == 200
    status, body = post(t, "/api/answer", {"id": s["query"]["id"], "action": "good"})
    assert status == 409  # answered already (or closed): a double press never answers the next question
    none, v = judging.wait()
    assert none is None and v is not None and (v.score, v.info["key"], v.info["via"]) == (-1, "b", "key")
    assert t.tally == {"good": 1, "bad": 1, "skip": 0, "timeout": 0}


def test_bad_requests_get_one_line_errors(teacher, clip):
    t = teacher(timeout_s=30)
    judging = Judging(t, [make_query(clip)])
    qid = open_question(t)["query"]["id"]
    status, body = post(t, "/api/answer", {"id": qid, "action": "great"})
    assert status == 400 and body["error"] == "action: expected one of ['good', 'bad', 'skip'], received 'great'"
    assert post(t, "/api/answer", {"id": qid, "action": "good", "via": "mouse"})[0] == 400
    status, _, raw = request(t, "/api/answer", b"action=good", ctype="application/x-www-form-urlencoded")
    assert status == 415 and b"expected application/json" in raw  # a cross-site form cannot answer
    assert request(t, "/api/answer", b"{not json")[0] == 400
    assert request(t, "/api/answer", b"[1]")[0] == 400
    status, _, raw = request(t, "/api/answer", b"[" * 16_000)  # nested past Python's recursion limit
    assert status == 400 and b"RecursionError" in raw
    status, _, raw = request(t, "/api/state", host="evil.example:80")  # DNS rebinding: refused
    assert status == 403 and b"evil.example" in raw
    assert request(t, "/api/state?since=-1", host="localhost:9000")[0] == 200  # an SSH tunnel's local port
    assert request(t, "/api/state?since=x")[0] == 400
    assert request(t, "/nothing")[0] == 404 and request(t, "/api/nothing", {})[0] == 404
    assert state(t)["query"]["id"] == qid  # none of that answered the question
    assert post(t, "/api/answer", {"id": qid, "action": "skip"})[0] == 200
    (v,) = judging.wait()
    assert v is not None and (v.score, v.text, v.info["key"]) == (0, "skip", " ")


def test_an_answer_may_carry_advice_when_the_run_takes_it(teacher, clip):
    plain = teacher(timeout_s=30)
    judging = Judging(plain, [make_query(clip)])
    qid = open_question(plain)["query"]["id"]
    status, body = post(plain, "/api/answer", {"id": qid, "action": "good", "advice": [0, 0, 1, 0]})
    assert status == 400 and body["error"].startswith("advice: this run takes no advice (feedback.advice is off)")
    assert post(plain, "/api/answer", {"id": qid, "action": "good"})[0] == 200
    assert judging.wait()[0].advice is None
    t = teacher(timeout_s=30, advise=True)
    judging = Judging(t, [make_query(clip)])
    s = open_question(t)
    assert s["advice"] is True
    qid = s["query"]["id"]
    status, body = post(t, "/api/answer", {"id": qid, "action": "good", "advice": [0, 2, 0, 0]})
    assert status == 400 and "expected 4 of -1, 0, 1" in body["error"]
    assert post(t, "/api/answer", {"id": qid, "action": "bad", "advice": [1, 0, -1, 1]})[0] == 200
    (v,) = judging.wait()
    assert v.score == -1 and v.advice == (1, 0, -1, 1)


def test_no_answer_in_timeout_s_is_neutral_and_counted(teacher, clip):
    t = teacher(timeout_s=0.6)
    t0 = time.monotonic()
    (v,) = t.judge([make_query(clip)])  # no page is open: training waits, then goes on
    assert time.monotonic() - t0 >= 0.6
    assert v is not None and (v.score, v.text, v.error, v.latency_s) == (0, "", None, 0.6)
    assert v.info == {"timeout": 1}  # the flag keyboard_human sets
    assert t.tally == {"good": 0, "bad": 0, "skip": 0, "timeout": 1}
    printed = t.out.getvalue()
    assert f"a question is waiting and no page is open: open {t.url} (neutral after 0.6 s)" in printed
    assert "env 0 run step 6: no answer in 0.6 s: neutral" in printed
    assert state(t)["last"]["text"] == "no answer in 0.6 s: neutral"


def test_closing_the_teacher_ends_an_open_question_without_an_answer(teacher, clip):
    t = teacher(timeout_s=0)  # no timeout: only an answer, a quit or the run's end closes a question
    judging = Judging(t, [make_query(clip)])
    open_question(t)
    t0 = time.monotonic()
    t.close()  # the run ends (a signal, an error) while a question is open
    (v,) = judging.wait(timeout=10)
    assert time.monotonic() - t0 < 10 and v is not None and v.score == 0 and not v.answered


def test_pause_stops_the_clock_and_is_not_counted_in_the_reaction_time(teacher, clip):
    t = teacher(timeout_s=1.0)
    judging = Judging(t, [make_query(clip)])
    qid = open_question(t)["query"]["id"]
    assert post(t, "/api/pause", {"paused": True}) == (200, {"ok": True, "paused": True})
    status, body = post(t, "/api/answer", {"id": qid, "action": "good"})
    assert status == 409 and body["error"] == "paused: resume before answering"
    for _ in range(3):  # 1.5 s paused, past timeout_s: the question stays open (the page keeps polling)
        time.sleep(0.5)
        s = state(t)
        assert s["paused"] and s["query"] is not None and 0.5 < s["query"]["remaining_s"] <= 1.0
    assert post(t, "/api/pause", {}) == (200, {"ok": True, "paused": False})  # no value: toggle
    time.sleep(0.2)
    assert post(t, "/api/answer", {"id": qid, "action": "good", "via": "key"})[0] == 200
    (v,) = judging.wait()
    assert v is not None and v.score == 1 and "timeout" not in v.info
    assert 0.2 <= v.info["reaction_s"] < 1.0  # the 1.5 s paused are not in it
    assert post(t, "/api/pause", {"paused": "yes"})[0] == 400


def test_a_pause_ends_when_no_page_is_open(teacher, clip, monkeypatch):
    monkeypatch.setattr(web_server, "PAGE_SEEN_S", 0.3)
    t = teacher(timeout_s=0.8)
    judging = Judging(t, [make_query(clip)])
    open_question(t)
    post(t, "/api/pause", {"paused": True})
    t0 = time.monotonic()
    (v,) = judging.wait(10)  # the page that paused is gone: the question is not left open forever
    assert v is not None and v.info == {"timeout": 1} and time.monotonic() - t0 < 5


def test_a_stopping_run_ends_the_open_question_neutral(teacher, clip):
    from lafite_core.feedback.sources import set_run_stopping

    t = teacher(timeout_s=300)
    judging = Judging(t, [make_query(clip)])
    open_question(t)
    set_run_stopping(True)  # what lafite train's first SIGINT / SIGTERM does
    try:
        (v,) = judging.wait(10)  # within a second or so, not after 300 s
    finally:
        set_run_stopping(False)
    assert v is not None and v.score == 0 and v.info == {"timeout": 1, "stopped": 1}
    assert "the run is stopping: neutral" in t.out.getvalue()


def test_a_question_due_while_the_run_is_stopping_is_not_posted(teacher, clip):
    from lafite_core.feedback.sources import set_run_stopping

    t = teacher(timeout_s=300, envs="all", max_per_step=2)
    said = t.out.getvalue()  # the page's address
    assert t.session.qid == 0
    set_run_stopping(True)
    try:
        verdicts = Judging(t, [make_query(clip, env=0), make_query(clip, env=1)]).wait(10)
    finally:
        set_run_stopping(False)
    assert [(v.score, v.info) for v in verdicts] == [(0, {"timeout": 1, "stopped": 1})] * 2
    assert t.session.qid == 0 and t.out.getvalue() == said  # the page was never given them


def test_quit_stops_training(teacher, clip):
    t = teacher(timeout_s=30)
    judging = Judging(t, [make_query(clip)])
    open_question(t)
    assert post(t, "/api/quit", {}) == (200, {"ok": True, "at_once": True})
    with pytest.raises(StopTraining, match="web_human: the teacher pressed quit"):
        judging.wait()
    assert "web_human: quit: saving a checkpoint and stopping" in t.out.getvalue()

    t = teacher(timeout_s=30)
    assert post(t, "/api/quit", {}) == (200, {"ok": True, "at_once": False})  # between questions
    assert state(t)["quitting"] is True
    with pytest.raises(StopTraining):
        t.judge([make_query(clip, env=1)])  # the next step's judge stops, asked or not


def test_a_taken_port_is_refused_in_one_line(teacher):
    first = teacher()
    with pytest.raises(ValueError) as err:
        WebTeacher(LIFT, WebOptions(port=first.port), out=io.StringIO())
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"feedback.options.port: 127.0.0.1:{first.port} is already in use")
    assert f"--set feedback.options.port={first.port + 1}" in msg and "0 picks a free one" in msg


def test_it_listens_on_loopback_only(teacher):
    t = teacher()
    assert t.session.httpd.server_address[0] == "127.0.0.1"
    assert t.url == f"http://127.0.0.1:{t.port}/" and t.port > 0
    assert f"web_human: teach at {t.url}" in t.out.getvalue()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the outgoing interface
        lan_ip = probe.getsockname()[0]
    except OSError:
        lan_ip = "127.0.0.1"
    finally:
        probe.close()
    if lan_ip.startswith("127."):
        pytest.skip("this machine has no non-loopback IPv4 address to try")
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection((lan_ip, t.port), timeout=5).close()


def test_options_are_checked_with_one_line_errors():
    cases = {
        "prot": (8765, "feedback.options: unknown option 'prot'"),
        "port": (70000, "feedback.options.port: must be in [0, 65535], received 70000"),
        "timeout_s": (-1, "feedback.options.timeout_s: must be >= 0, received -1"),
        "max_per_step": (0, "feedback.options.max_per_step: must be >= 1, received 0"),
        "envs": ([-1], "feedback.options.envs: expected env indices (integers >= 0) or 'all', received [-1]"),
        "fps": (0, "feedback.options.fps: must be in (0, 60], received 0"),
        "keys": ({"good": "gg"}, "feedback.options.keys.good: expected one character, received 'gg'"),
    }
    for option, (value, message) in cases.items():
        with pytest.raises(ValueError) as err:
            make_source(LIFT, {option: value, "port": 0} if option != "port" else {option: value})
        assert str(err.value).startswith(message), str(err.value)
    # with advice on, a verdict key may not be an advice key (the page would take it as advice first)
    with pytest.raises(ValueError, match=r"feedback.options.keys: \['c'\] are advice keys when feedback.advice is on"):
        make_source(LIFT, {"keys": {"good": "c"}, "port": 0}, types.SimpleNamespace(advice=True))


def test_it_is_a_registered_source_that_wants_frames():
    from lafite_core.plugins import collect_registry, make_plugin_manager

    registry = collect_registry(make_plugin_manager())
    assert registry.sources["web_human"] is make_source
    assert WebTeacher.wants_frames is True


# ---- a real browser ----

BROWSER_HINT = "apt-get install -y chromium chromium-driver; pip install selenium (the dev extra)"


def _find_browser() -> tuple[str, str] | str:
    """``(chromium, chromedriver)`` paths, or why they are not usable."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed"
    chromium = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
    driver = shutil.which("chromedriver")
    if chromium is None or driver is None:
        return "chromium and chromedriver are not both on PATH"
    return chromium, driver


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium driven by Selenium (module-wide: starting one takes a second or two)."""
    found = _find_browser()
    if isinstance(found, str):
        if os.environ.get("LAFITE_REQUIRE_BROWSER"):
            pytest.fail(f"LAFITE_REQUIRE_BROWSER is set but {found}: {BROWSER_HINT}")
        pytest.skip(f"the browser tests need a headless Chromium: {found} ({BROWSER_HINT}; CI installs them)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver_path = found
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1200,860"):
        options.add_argument(arg)
    driver = webdriver.Chrome(options=options, service=Service(executable_path=driver_path))
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


def until(predicate, timeout: float = 20.0, what: str = "the page"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def page_shows_question(driver, qid: int) -> bool:
    """The page shows question ``qid`` with its clip loaded and its buttons enabled."""
    return bool(
        driver.execute_script(
            "const img = document.getElementById('clip');"
            "return state && state.query && state.query.id === arguments[0] && !img.hidden && img.complete"
            " && img.naturalWidth > 0 && !document.getElementById('good').disabled;",
            qid,
        )
    )


def press(driver, key: str) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(driver).send_keys(key).perform()


def test_the_page_in_a_real_browser(teacher, clip, browser):
    from selenium.webdriver.common.by import By

    t = teacher(timeout_s=30)
    q = make_query(clip)
    browser.get(t.url)
    until(lambda: browser.find_element(By.ID, "status").text == "training", what="the page to connect")
    assert browser.find_element(By.ID, "task-name").text == "lift"
    assert [b.text for b in browser.find_elements(By.CSS_SELECTOR, "#buttons button")] == [
        "Good move G",
        "Bad move B",
        "Skip SPACE",
        "Pause P",
        "Quit Q",
    ]

    # question 1: the clip plays (real 128 x 128 frames, several of them shown), the scene text; click Good
    judging = Judging(t, [q])
    until(lambda: page_shows_question(browser, 1), what="question 1")
    img = browser.find_element(By.ID, "clip")
    assert browser.execute_script("return [arguments[0].naturalWidth, arguments[0].naturalHeight]", img) == [128, 128]
    seen = set()
    until(lambda: seen.add(img.get_attribute("data-frame")) or len(seen) >= 3, 10, "the clip to animate")
    assert browser.execute_script("return document.getElementById('scene').textContent") == q.scene_text
    assert "episode step 6" in browser.find_element(By.ID, "meta").text
    browser.find_element(By.ID, "good").click()
    (v,) = judging.wait()
    assert v is not None and (v.score, v.info["via"], v.info["key"]) == (1, "click", "g")

    # question 2: the B key; question 3: an ignored key, then space (skip)
    judging = Judging(t, [q])
    until(lambda: page_shows_question(browser, 2), what="question 2")
    press(browser, "b")
    (v,) = judging.wait()
    assert v is not None and (v.score, v.info["via"]) == (-1, "key")
    judging = Judging(t, [q])
    until(lambda: page_shows_question(browser, 3), what="question 3")
    press(browser, "x")
    until(lambda: "key 'x' ignored" in browser.find_element(By.ID, "message").text, 5, "the hint")
    assert state(t)["query"]["id"] == 3  # still open
    press(browser, " ")
    (v,) = judging.wait()
    assert v is not None and (v.score, v.text) == (0, "skip")

    # question 4: P pauses (answers refused, the clock stops), P resumes, then the Bad button
    judging = Judging(t, [q])
    until(lambda: page_shows_question(browser, 4), what="question 4")
    press(browser, "p")
    until(lambda: browser.find_element(By.ID, "status").text == "paused", 5, "the pause")
    assert state(t)["paused"] and browser.find_element(By.ID, "bad").get_attribute("disabled")
    press(browser, "g")  # refused while paused
    time.sleep(0.3)
    assert state(t)["query"]["id"] == 4
    browser.find_element(By.ID, "pause").click()
    until(lambda: page_shows_question(browser, 4), 5, "the resume")
    browser.find_element(By.ID, "bad").click()
    (v,) = judging.wait()
    assert v is not None and (v.score, v.info["via"]) == (-1, "click")
    tally = [f"tally-{a}" for a in ("good", "bad", "skip", "timeout")]
    until(lambda: [browser.find_element(By.ID, i).text for i in tally] == ["1", "2", "1", "0"], 5, "the tally")

    # question 5: Quit stops training; the page then says so
    judging = Judging(t, [q])
    until(lambda: page_shows_question(browser, 5), what="question 5")
    browser.find_element(By.ID, "quit").click()
    with pytest.raises(StopTraining):
        judging.wait()
    t.close()
    until(lambda: "training ended" in browser.find_element(By.ID, "status").text, 10, "the end")


# ---- a real `lafite train` run, taught in the browser ----

RUN = [
    "feedback.options={port: 0, timeout_s: 4.0, envs: [0], max_per_step: 1}",
    "feedback.schedule={name: every_k, k: 4}",
    "feedback.model={}",  # every scheduled query about env 0 goes to the page
    "env.num_envs=2",
    "env.workers=1",
    "env.horizon=20",
    "train.total_steps=100000",  # never reached: the test quits from the page
    "train.rsl_rl.num_steps_per_env=8",
    "eval.episodes=1",
]


class Training:
    """``lafite train`` in a subprocess, its stderr collected line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "lafite_core.cli", "train", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)

    @property
    def stderr(self) -> str:
        return "".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 120.0) -> str:
        def found():
            m = re.search(pattern, self.stderr)
            if m:
                return m.group(1)
            assert self.proc.poll() is None or self.reader.is_alive(), f"lafite exited:\n{self.stderr[-3000:]}"
            return None

        return until(found, timeout, f"{pattern!r} in lafite's stderr")

    def finish(self, timeout: float = 120.0) -> int:
        rc = self.proc.wait(timeout)
        self.reader.join(10)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def test_a_direction_clicked_in_the_browser_is_the_answers_advice(teacher, clip, browser):
    from selenium.webdriver.common.by import By

    t = teacher(timeout_s=30, advise=True)
    browser.get(t.url)
    judging = Judging(t, [make_query(clip)])
    until(lambda: page_shows_question(browser, 1), what="the question")
    assert browser.find_element(By.ID, "advice").is_displayed()
    browser.find_element(By.ID, "adv-left").click()  # the viewer's left: the robot's right, world -y
    browser.find_element(By.ID, "adv-close").click()
    browser.find_element(By.ID, "adv-up").click()
    browser.find_element(By.ID, "adv-up").click()  # a second press clears it
    assert browser.find_element(By.ID, "adv-left").get_attribute("aria-pressed") == "true"
    browser.find_element(By.ID, "good").click()
    (v,) = judging.wait()
    assert v.score == 1 and v.advice == (0, -1, 0, 1) and v.info["via"] == "click"


def test_a_training_run_taught_in_the_browser(browser, tmp_path):
    """Four answers (click and keys), then the page closes: training waits and the question times out to
    neutral; a new page quits. feedback.jsonl holds exactly those verdicts, with the scene text shown, and
    `feedback.source: replay` replays them."""
    from selenium.webdriver.common.by import By

    out = tmp_path / "web"
    run = Training("configs/lift_web.yaml", *sets(RUN), "--no-progress", "--out", str(out))
    home = browser.current_window_handle
    try:
        url = run.wait_for(r"web_human: teach at (http://127\.0\.0\.1:\d+/)")
        browser.switch_to.new_window("tab")
        browser.get(url)
        answers = [("click", "good"), ("key", "bad"), ("click", "bad"), ("key", "good")]
        shown = []
        for qid, (via, action) in enumerate(answers, start=1):
            until(lambda qid=qid: page_shows_question(browser, qid), 120, f"question {qid} of the run")
            q = browser.execute_script("return state.query")
            src = browser.find_element(By.ID, "clip").get_attribute("src")
            with urllib.request.urlopen(src, timeout=10) as r:  # what the page shows: a real camera frame
                frame = decode_png(r.read())
            assert frame.shape == (128, 128, 3) and frame.std() > 10
            assert q["frames"] >= 2  # the reference state's frame and one per step since
            shown.append(browser.execute_script("return document.getElementById('scene').textContent"))
            if via == "click":
                browser.find_element(By.ID, action).click()
            else:
                press(browser, {"good": "g", "bad": "b"}[action])
            until(lambda qid=qid: browser.execute_script("return !state.query || state.query.id !== arguments[0]", qid))
        browser.close()  # the page goes away mid-run: training waits, then the question is neutral
        browser.switch_to.window(home)
        run.wait_for(r"web_human: env 0 run step (\d+): no answer in 4 s: neutral", 60)
        assert run.proc.poll() is None  # still training
        browser.switch_to.new_window("tab")
        browser.get(url)
        until(lambda: browser.execute_script("return !!state && !!state.query && !state.query.answered"), 60)
        browser.find_element(By.ID, "quit").click()
        rc = run.finish()
        assert rc == 0, run.stderr[-3000:]
    finally:
        run.kill()
        if browser.current_window_handle != home:
            browser.close()
            browser.switch_to.window(home)

    assert "stopped (web_human: the teacher pressed quit)" in run.stderr
    rows = read_jsonl(out / "feedback.jsonl")
    assert [r["score"] for r in rows[:4]] == [1, -1, -1, 1]
    assert [(r["info"]["via"], r["info"]["key"]) for r in rows[:4]] == [
        ("click", "g"),
        ("key", "b"),
        ("click", "b"),
        ("key", "g"),
    ]
    assert [r["scene_text"] for r in rows[:4]] == shown  # the person saw exactly the logged scene text
    assert all(0 < r["info"]["reaction_s"] < 60 for r in rows[:4])
    timed_out = rows[4:]
    assert timed_out and all(r["score"] == 0 and r["info"] == {"timeout": 1} for r in timed_out)
    assert all(r["latency_s"] == 4.0 for r in timed_out)
    assert all(r["source"] == "web_human" and r["env"] == 0 for r in rows)
    assert any(out.glob("model_*.pt"))  # quit saved a checkpoint

    # the session replays: a rerun with the same seed asks the same (env, step) questions, answered as recorded
    replayed = tmp_path / "replayed"
    total = 16 * (max(r["step"] for r in rows) // 8 + 1)  # the PPO iterations (8 steps x 2 envs) that hold them all
    same = [s for s in RUN if not s.startswith(("feedback.options", "train.total_steps"))]
    lafite(
        "train",
        "configs/lift_web.yaml",
        *sets([*same, f"train.total_steps={total}", "feedback.source=replay", f"feedback.options={{path: {out}}}"]),
        "--no-progress",
        "--out",
        str(replayed),
    )
    again = [r for r in read_jsonl(replayed / "feedback.jsonl") if r["env"] == 0][: len(rows)]
    assert [(r["step"], r["score"]) for r in again] == [(r["step"], r["score"]) for r in rows]
    assert {r["source"] for r in again} == {"replay:web_human"}


def test_lafite_train_refuses_a_taken_port_in_one_line(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "lafite_core.cli", "train", "configs/lift_web.yaml"]
            + ["--set", f"feedback.options.port={port}", "--out", str(tmp_path / "never")],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        taken.close()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if "feedback.options.port" in x]
    assert f"127.0.0.1:{port} is already in use" in line and f"--set feedback.options.port={port + 1}" in line
