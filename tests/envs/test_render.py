"""Rendering on a machine without a display: frames of every task, evaluation videos, clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import lafite

from lafite_core.config import ConfigError, config_from_dict
from lafite_core.envs import render
from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.envs.vector_env import PandaVectorEnv, StepResult
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.loop import FeedbackLoop
from lafite_core.feedback.schedulers import EveryK
from lafite_core.feedback.sources import FeedbackSource
from lafite_core.training.train import env_kwargs, train
from lafite_core.values import Verdict

imageio = pytest.importorskip("imageio.v3", reason='videos are an extra: pip install "lafite[video]"')


def _frames(name):
    """In a fresh process (MUJOCO_GL is chosen before mujoco is imported): a frame at reset and
    after 12 steps of moving the arm, as .npy bytes on stdout."""
    code = f"""
import io, sys, numpy as np
from lafite_core.envs.panda_env import PandaTaskEnv
env = PandaTaskEnv({name!r}, render_mode="rgb_array", width=64, height=64)
env.reset(seed=0)
a = env.render()
for _ in range(12):
    env.step(np.array([0.0, 1.0, -0.5, 1.0]))
b = env.render()
env.close()
buf = io.BytesIO(); np.save(buf, np.stack([a, b])); sys.stdout.buffer.write(buf.getvalue())
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    import io

    return np.load(io.BytesIO(proc.stdout))


@pytest.mark.parametrize("name", sorted(BUILTIN_TASKS))
def test_a_frame_of_every_task_is_not_blank_and_follows_the_robot(name):
    before, after = _frames(name)
    assert before.shape == (64, 64, 3) and before.dtype == np.uint8
    assert before.std() > 10  # a scene, not a blank or uniform image
    assert np.abs(before.astype(int) - after).mean() > 0.5  # the arm moved, the picture changed


def test_no_opengl_backend_is_one_line_naming_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_probe", lambda backend: False)
    monkeypatch.delitem(sys.modules, "mujoco", raising=False)
    with pytest.raises(render.RenderError) as exc:
        render.choose_gl()
    assert "neither EGL nor OSMesa" in str(exc.value) and "libegl1 libosmesa6" in str(exc.value)
    assert "\n" not in str(exc.value)


def test_eval_video_decodes_to_one_frame_per_step(tmp_path):
    run = tmp_path / "run"
    cfg = config_from_dict(
        {
            "env": {"num_envs": 2, "workers": 1, "horizon": 12},
            "train": {"total_steps": 32, "rsl_rl": {"num_steps_per_env": 16}},
            "eval": {"episodes": 1},
        }
    )
    train(cfg, run, progress=False)

    def video(path, *extra, expect=0):
        return lafite("eval", str(run), "--video", str(path), *extra, expect=expect)

    clip = tmp_path / "clip.mp4"
    proc = video(clip, "--episodes", "2")
    frames = imageio.imread(clip, plugin="FFMPEG", index=None)
    # two episodes of at most 12 steps (horizon): the first frame of each, then one per step
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("lafite:")][-1]
    assert f"{frames.shape[0]} frames" in line and "2 episodes" in line
    assert frames.shape[1:] == (256, 256, 3) and 2 * 2 <= frames.shape[0] <= 2 * 13
    assert not (run / "eval.mp4").exists() and json.loads((run / "eval.json").read_text())["episodes"] == 1
    video("clip.gif", "--episodes", "1")  # a bare file name: into the run's directory, whatever the cwd
    assert imageio.imread(run / "clip.gif", index=None).shape[0] >= 2
    bad = video(tmp_path / "clip.avi", expect=2)
    assert "expected a .mp4 or .gif file name" in bad.stderr


class _Recorder(FeedbackSource):
    """Answers good, then neutral, then good ... and keeps every query it was asked."""

    name = "recorder"
    wants_frames = True

    def __init__(self):
        self.queries, self.answers = [], [1, 0]

    def judge(self, queries):
        self.queries.extend(queries)
        return [Verdict(self.answers[(len(self.queries) - 1) % 2]) for _ in queries]


def test_queries_carry_the_clip_since_the_reference_state():
    task = BUILTIN_TASKS["lift"]
    source = _Recorder()
    cfg = config_from_dict({"env": {"num_envs": 1, "horizon": 10}})
    kwargs = env_kwargs(cfg, task, source)
    assert kwargs["render_mode"] == "rgb_array" and (kwargs["width"], kwargs["camera"]) == (128, "frontview")
    kwargs.update(width=48, height=48)
    venv = PandaVectorEnv(kwargs, num_envs=1, workers=1)
    try:
        loop = FeedbackLoop(task, source=source, scheduler=EveryK(1, 4), describe=describe_transition, num_envs=1)
        _, infos = venv.reset(seed=0)
        first = venv.frames[0]
        assert np.array_equal(infos["frame"][0], first) and infos["_frame"].all()
        loop.start(list(infos["scene"]), venv.frames)
        resets = []
        for step in range(14):
            out = venv.step(np.array([[0.6, 0.0, 0.4, -1.0]], np.float32))
            res, infos = StepResult.from_infos(*out), out[4]
            done = res.terminated | res.truncated
            assert infos["frame"].shape == (1, 48, 48, 3) and np.array_equal(venv.render()[0], infos["frame"][0])
            if done[0]:  # the ended episode's last frame in final_info, the next one's first in frame
                assert infos["_final_info"][0] and np.array_equal(infos["final_info"]["frame"][0], res.frames[0])
                resets.append(res.reset_frames[0])
                assert np.array_equal(resets[-1], infos["frame"][0])
            loop.process(step, np.zeros((1, 4)), res.rewards, res.scenes, done, res.reset_scenes,
                         frames=res.frames, reset_frames=res.reset_frames)  # fmt: skip
    finally:
        venv.close()
    clips = [q.transition.frames for q in source.queries]
    # every 4th step and the episode's end (step 10): good at 4, neutral at 8, good at 10, neutral at 14
    assert [q.transition.after.step for q in source.queries] == [4, 8, 10, 4]
    assert [len(c) for c in clips] == [5, 5, 7, 5]
    assert all(f.shape == (48, 48, 3) and f.dtype == np.uint8 for c in clips for f in c)
    assert np.array_equal(clips[0][0], first)  # the clip starts at the reference state ...
    assert all(not np.array_equal(a, b) for a, b in zip(clips[0], clips[0][1:]))  # ... and the arm moves
    assert np.array_equal(clips[1][0], clips[0][-1])  # after a good verdict, the reference moves on
    assert np.array_equal(clips[2][:5], clips[1])  # after a neutral one, the clip goes on growing
    assert len(resets) == 1 and np.array_equal(clips[3][0], resets[0])  # a new episode, a new clip


def test_without_rendering_queries_have_no_frames_and_render_options_are_checked():
    cfg = config_from_dict({})
    assert "render_mode" not in env_kwargs(cfg, BUILTIN_TASKS["lift"])
    assert (
        env_kwargs(config_from_dict({"env": {"render": {"camera": "agentview"}}}), BUILTIN_TASKS["lift"])["camera"]
        == "agentview"
    )
    for bad, msg in [
        ({"size": 64}, "env.render.size: unknown key; valid keys are ['camera', 'height', 'width']"),
        ({"width": 8}, "env.render.width: expected an integer number of pixels in 16..2048, received 8"),
        ({"camera": 3}, "env.render.camera: expected a camera name such as frontview, received 3"),
    ]:
        with pytest.raises(ConfigError) as exc:
            config_from_dict({"env": {"render": bad}})
        assert str(exc.value) == msg
