"""The one start-and-poll helper behind llm_openai's llama.cpp server and llm_vllm's managed vLLM server."""

import sys
import types
from pathlib import Path

import httpx
import pytest

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.llm.serve import ServerProcess, free_port

TESTS = str(Path(__file__).parents[1])


def fake_server_cmd(port: int, delay_s: float = 0.0) -> list[str]:
    """A child process that serves tests/openai_server.py's loopback server on ``port`` after ``delay_s``."""
    code = (
        f"import sys, time; sys.path.insert(0, {TESTS!r}); time.sleep({delay_s}); print('starting', flush=True); "
        "from openai_server import FakeOpenAI; FakeOpenAI(port=int(sys.argv[1]), models=['judge']); time.sleep(600)"
    )
    return [sys.executable, "-c", code, str(port)]


def test_starts_polls_until_ready_and_stops(tmp_path):
    port = free_port()
    log = tmp_path / "server.log"
    server = ServerProcess(fake_server_cmd(port, delay_s=0.5), port, name="fake server", log_path=str(log))
    with server as url:
        assert url == f"http://127.0.0.1:{port}/v1"
        models = httpx.get(f"{url}/models", timeout=5).json()
        assert [m["id"] for m in models["data"]] == ["judge"]
    assert server.proc.poll() is not None  # the context manager stopped it
    assert "starting" in log.read_text()


def test_stop_terminates_the_child_and_is_idempotent():
    port = free_port()
    server = ServerProcess(fake_server_cmd(port), port, name="fake server")
    assert server.proc.poll() is None
    server.stop()
    assert server.proc.poll() is not None
    server.stop()


def test_a_server_that_exits_names_its_code_and_log(tmp_path):
    log = tmp_path / "server.log"
    cmd = [sys.executable, "-c", "import sys; print('no such model', file=sys.stderr); raise SystemExit(3)"]
    with pytest.raises(RuntimeError, match=rf"^crashing server exited with code 3; see {log}$"):
        ServerProcess(cmd, free_port(), name="crashing server", log_path=str(log))
    assert "no such model" in log.read_text()


def test_a_server_that_never_gets_ready_is_stopped():
    port = free_port()
    cmd = [sys.executable, "-c", "import time; time.sleep(60)"]
    with pytest.raises(
        RuntimeError, match=r"^silent server not ready after 0.5 s \(GET http://127.0.0.1:\d+/health\)$"
    ):
        ServerProcess(cmd, port, name="silent server", ready_path="/health", startup_timeout_s=0.5, poll_s=0.1)


def test_vllm_serve_uses_it(tmp_path):
    """llm_vllm's ``serve:`` starts vLLM through the helper; without vLLM installed it exits at once."""
    try:
        import vllm  # noqa: F401

        pytest.skip("vLLM is installed here: starting it would load a model")
    except ImportError:
        pass
    from lafite_vllm import make_source
    from lafite_vllm.teacher import VLLMServer

    assert issubclass(VLLMServer, ServerProcess)
    ctx = types.SimpleNamespace(run_dir=str(tmp_path))
    options = {"serve": {"model": "some/model", "startup_timeout_s": 60.0}}
    with pytest.raises(RuntimeError, match=r"vllm server exited with code 1; see .*vllm_server\.log"):
        make_source(BUILTIN_TASKS["lift"], options, ctx)
    assert "vllm" in (tmp_path / "vllm_server.log").read_text()


def test_llama_cpp_server_uses_it(tmp_path):
    """llm_openai's llama.cpp server starts through the helper: a model file that is not one makes
    it exit at once, reported by the helper (or, without llama-cpp-python, the install line)."""
    from lafite_openai.local_server import LlamaCppServer, llama_cpp_available

    assert issubclass(LlamaCppServer, ServerProcess)
    bad = tmp_path / "not_a_model.gguf"
    bad.write_text("not a GGUF file")
    match = r"^llama\.cpp server exited with code \d+" if llama_cpp_available() else "is not installed"
    with pytest.raises(RuntimeError, match=match):
        LlamaCppServer(bad, startup_timeout_s=60.0)
