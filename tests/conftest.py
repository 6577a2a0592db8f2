from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")

# MuJoCo fixes its OpenGL backend when it is first imported, and tests import it in this process
# before some of them render here: choose the offscreen backend (EGL, then OSMesa) first
from lafite_core.envs.render import RenderError, choose_gl  # noqa: E402

try:
    choose_gl()
except RenderError:
    pass  # no offscreen OpenGL here: the rendering tests say so themselves

from lafite_core.envs.tasks import BUILTIN_TASKS  # noqa: E402
from lafite_core.feedback.describe import describe_transition  # noqa: E402
from lafite_core.feedback.loop import FeedbackLoop  # noqa: E402
from lafite_core.feedback.schedulers import EveryK  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def sets(overrides):
    """``["a=1", "b=2"]`` -> ``["--set", "a=1", "--set", "b=2"]``."""
    return sum((["--set", s] for s in overrides), [])


def lafite(*args, timeout=600, expect=0):
    """Run the ``lafite`` CLI in a subprocess; fail the test with its stderr unless it exits ``expect``."""
    import subprocess

    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", *args], capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == expect, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="session")
def envs():
    """One real robosuite env per task, shared by the tests of a session (creating one takes ~1 s)."""
    from lafite_core.envs.panda_env import PandaTaskEnv

    made = {name: PandaTaskEnv(name) for name in BUILTIN_TASKS}
    yield made
    for env in made.values():
        env.close()


def run_policy(env, policy, steps, source, reference="since_last_verdict", seed=0, k=4, model=None):
    """Drive ``env`` with ``policy(scene)`` through a real FeedbackLoop; return (feedback sum, solved, verdicts).

    ``model``: a feedback model (:class:`~lafite_core.feedback.asking.ModelAsker`) between the loop
    and ``source``, its budget paced as if the run were over (the teacher gets what is left of it)."""
    task = env.task
    loop = FeedbackLoop(
        task, source=source, scheduler=EveryK(1, k), reference=reference, describe=describe_transition, num_envs=1,
        model=model, total_steps=1 if model is not None else 0,
    )  # fmt: skip
    _, info = env.reset(seed=seed)
    scene = info["scene"]
    loop.start([scene])
    total, solved, scores = 0.0, False, []
    for s in range(steps):
        action = np.asarray(policy(scene), dtype=np.float32)
        _, r, term, trunc, info = env.step(action)
        scene = info["scene"]
        before = loop.stats.queries
        rew = loop.process(s, action[None], np.array([r]), [scene], np.array([term or trunc]), [scene])
        if loop.stats.queries > before:
            scores.append(int(rew[0] - r))
        total += float(rew[0] - r)
        solved |= bool(term)
        if term or trunc:
            break
    return total, solved, scores


@pytest.fixture(scope="session")
def llama_server():
    """A real small LLM (SmolLM2-135M) served by llama.cpp on loopback, for the LLM tests."""
    from lafite_openai.local_server import INSTALL, LlamaCppServer, llama_cpp_available, smollm2_gguf

    gguf = smollm2_gguf()
    if gguf is None or not llama_cpp_available():
        if os.environ.get("LAFITE_REQUIRE_LLM"):
            pytest.fail(f"LAFITE_REQUIRE_LLM is set but the real LLM is not installed: {INSTALL}")
        pytest.skip(f"needs a real small LLM: {INSTALL} (CI installs it)")
    server = LlamaCppServer(gguf, threads=1)
    yield server.base_url
    server.stop()
