"""Rendering on a machine without a display: frames of every task, evaluation videos, clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import lafite

from lafite_core import render
from lafite_core.config import config_from_dict
from lafite_core.tasks import BUILTIN_TASKS
from lafite_core.training import train

imageio = pytest.importorskip("imageio.v3", reason='videos are an extra: pip install "lafite[video]"')


def _frames(name):
    """In a fresh process (MUJOCO_GL is chosen before mujoco is imported): a frame at reset and
    after 12 steps of moving the arm, as .npy bytes on stdout."""
    code = f"""
import io, sys, numpy as np
from lafite_core.panda_env import PandaTaskEnv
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
    gif = tmp_path / "clip.gif"
    video(gif, "--episodes", "1")
    assert imageio.imread(gif, index=None).shape[0] >= 2
    bad = video(tmp_path / "clip.avi", expect=2)
    assert "expected a .mp4 or .gif file name" in bad.stderr
