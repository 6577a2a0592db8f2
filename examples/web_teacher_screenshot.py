"""Screenshot of the browser teacher's page (docs/web_teacher.png) with a real Lift clip.

Needs a headless Chromium and its driver (Debian: ``apt-get install chromium chromium-driver``)
and ``pip install selenium`` (the dev extra). Usage::

    python examples/web_teacher_screenshot.py [--out docs/web_teacher.png]
"""

from __future__ import annotations

import argparse
import json
import shutil
import threading
import time
import urllib.request

import numpy as np

from lafite_core import BUILTIN_TASKS, PandaTaskEnv, Query, StopTraining, Transition, describe_transition
from lafite_web_human import WebOptions, WebTeacher


def approach_clip(steps: int = 8) -> Query:
    """A query about the gripper moving toward the cube, with the camera's frames of it."""
    task = BUILTIN_TASKS["lift"]
    env = PandaTaskEnv(task, render_mode="rgb_array", width=128, height=128)
    _, info = env.reset(seed=0)
    scenes, frames, actions = [info["scene"]], [env.render()], []
    for _ in range(steps):
        sc = scenes[-1]
        target = np.array(sc.position("cube")) + [0.0, 0.0, 0.06]
        move = np.clip((target - np.array(sc.position("gripper"))) * 15, -1, 1)
        action = np.array([*move, -1.0], dtype=np.float32)
        _, _, _, _, info = env.step(action)
        scenes.append(info["scene"])
        frames.append(env.render())
        actions.append(tuple(round(float(a), 3) for a in action))
    env.close()
    tr = Transition(scenes[0], scenes[-1], tuple(actions), scenes[-2], frames=tuple(frames))
    return Query(0, 411, "lift", tr, describe_transition(task, tr), task.phase(scenes[0]))


def judge_quietly(teacher: WebTeacher, q: Query) -> None:
    try:
        teacher.judge([q])
    except StopTraining:  # the quit at the end
        pass


def post(url: str, path: str, body: dict) -> None:
    req = urllib.request.Request(url + path, json.dumps(body).encode(), {"Content-Type": "application/json"})
    urllib.request.urlopen(req, timeout=10).read()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/web_teacher.png")
    args = ap.parse_args()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    q = approach_clip()
    teacher = WebTeacher(BUILTIN_TASKS["lift"], WebOptions(port=0, timeout_s=30))
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver_path = shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        raise SystemExit("needs chromium and chromedriver on PATH (Debian: apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1180,760"):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service(executable_path=driver_path))
    try:
        for action in ("good", "good", "bad", "skip", None):  # a tally that is not all zeros, then the shot
            done = threading.Thread(target=judge_quietly, args=(teacher, q), daemon=True)
            done.start()
            while teacher.session.snapshot()["query"] is None:
                time.sleep(0.05)
            if action is None:
                break
            post(teacher.url, "api/answer", {"id": teacher.session.snapshot()["query"]["id"], "action": action})
            done.join()
        driver.get(teacher.url)
        time.sleep(1.0)
        driver.save_screenshot(args.out)
        print(f"wrote {args.out}")
    finally:
        driver.quit()
        post(teacher.url, "api/quit", {})
        teacher.close()


if __name__ == "__main__":
    main()
