"""Image-aware LLM teachers: ``feedback.options.images`` sends the motion's frames as image parts."""

import base64
import io

import numpy as np
import pytest
from openai_server import FakeOpenAI
from PIL import Image

from lafite_core.config import config_from_dict
from lafite_core.feedback.sources import TeacherUnavailable
from lafite_core.llm.prompts import ASK
from lafite_core.training.train import train


def _cfg(url, images, **extra):
    return config_from_dict(
        {
            "env": {"num_envs": 2, "workers": 1, "horizon": 12, "render": {"width": 32, "height": 32}},
            "feedback": {
                "source": "llm_openai",
                "options": {"base_url": url, "tools": "none", "images": images, "cache": False, **extra},
            },
            "train": {"total_steps": 32, "rsl_rl": {"num_steps_per_env": 16}},
            "eval": {"episodes": 1},
        }
    )


def _decode(part):
    assert part["type"] == "image_url"
    head, data = part["image_url"]["url"].split(",", 1)
    assert head == "data:image/png;base64"
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))))


@pytest.mark.parametrize("images, most", [("first_last", 2), ("all", 3)])
def test_questions_carry_the_clip_as_png_image_parts(tmp_path, images, most):
    server = FakeOpenAI(default=("reply", "good move"))
    try:
        train(_cfg(server.base_url, images, max_images=3), tmp_path / "run", progress=False)
    finally:
        server.close()
    check, *asked = server.requests
    probe = check["messages"][1]["content"]
    assert [p["type"] for p in probe] == ["text", "image_url", "image_url"]  # the start-up check asks with images
    assert asked, "training asked no question"
    counts = set()
    for body in asked:
        text, *parts = body["messages"][1]["content"]
        assert text["type"] == "text" and ASK in text["text"]
        frames = [_decode(p) for p in parts]
        assert all(f.shape == (32, 32, 3) for f in frames)
        counts.add(len(frames))
        assert f"{len(frames)} camera images of the motion" in text["text"]
        assert not np.array_equal(frames[0], frames[-1])  # the arm moved between the first and the last
    assert max(counts) == most  # every 4th step: 5 frames, sent as first+last or 3 evenly spaced


def test_text_only_is_the_default_and_sends_no_images(tmp_path):
    server = FakeOpenAI(default=("reply", "bad move"))
    try:
        cfg = _cfg(server.base_url, "none")
        train(cfg, tmp_path / "run", progress=False)
    finally:
        server.close()
    assert all(isinstance(m["content"], str) for body in server.requests for m in body["messages"])


def test_a_server_that_rejects_images_stops_the_run_at_start_with_one_line(tmp_path):
    server = FakeOpenAI(text_only=True)
    try:
        with pytest.raises(TeacherUnavailable) as exc:
            train(_cfg(server.base_url, "first_last"), tmp_path / "run", progress=False)
    finally:
        server.close()
    msg = str(exc.value)
    assert "the server rejected a question with images (llm_openai: HTTP 400" in msg
    assert "is not a multimodal model" in msg and "feedback.options.images: none" in msg and "\n" not in msg
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_images_option_is_validated(tmp_path):
    with pytest.raises(ValueError) as exc:
        train(_cfg("http://127.0.0.1:9/v1", "video"), tmp_path / "run", progress=False)
    assert "feedback.options.images: expected one of ['none', 'first_last', 'all'], received 'video'" in str(exc.value)
