import json
import os
import subprocess
import sys
import types

import pytest

from lafite_core import FeedbackSource, Verdict, hookimpl
from lafite_core.cli import main
from lafite_core.plugins import PluginError, collect_registry, make_plugin_manager, register_plugin


class EchoSource(FeedbackSource):
    name = "echo"

    def __init__(self, task, options, ctx=None):
        self.task = task

    def judge(self, queries):
        return [Verdict(1, text="good move", source=self.name) for _ in queries]


class FakePlugin:
    @hookimpl
    def register_feedback_sources(self, register):
        register("echo", EchoSource)


@pytest.fixture
def pm():
    pm = make_plugin_manager()
    register_plugin(pm, FakePlugin(), "fake")
    yield pm
    pm.unregister(name="fake")


def test_builtin_plugins_come_from_entry_points():
    reg = collect_registry(make_plugin_manager())
    assert reg.owners[("sources", "rule_oracle")] == "rule_oracle"
    assert reg.owners[("tasks", "lift")] == "core"
    assert {"lift", "stack", "door", "pick_place_can", "nut_assembly_square"} <= set(reg.tasks)
    assert "distance" in reg.tools and "every_k" in reg.schedulers


def test_fake_plugin_registers_a_source(pm):
    reg = collect_registry(pm)
    assert reg.owners[("sources", "echo")] == "fake"


def test_duplicate_source_names_both_plugins(pm):
    class Again:
        @hookimpl
        def register_feedback_sources(self, register):
            register("echo", EchoSource)

    register_plugin(pm, Again(), "again")
    with pytest.raises(PluginError, match="source 'echo' is registered by both plugin 'fake' and plugin 'again'"):
        collect_registry(pm)


def test_misspelt_hook_names_plugin_and_valid_hooks():
    class Typo:
        @hookimpl
        def register_feedback_source(self, register):
            pass

    pm = make_plugin_manager(load_entrypoints=False)
    with pytest.raises(PluginError, match=r"plugin 'typo' implements unknown hook 'register_feedback_source'; valid"):
        register_plugin(pm, Typo(), "typo")


def test_misspelt_argument_names_the_plugin():
    class BadArg:
        @hookimpl
        def register_tasks(self, regster):
            pass

    pm = make_plugin_manager(load_entrypoints=False)
    with pytest.raises(PluginError, match=r"plugin 'badarg'.*regster"):
        register_plugin(pm, BadArg(), "badarg")


def test_only_loads_named_plugins(monkeypatch):
    monkeypatch.setenv("LAFITE_LOAD_PLUGINS", "nothing_here")
    reg = collect_registry(make_plugin_manager())
    assert "rule_oracle" not in reg.sources and "lift" in reg.tasks
    from lafite_core.config import ConfigError, config_from_dict
    from lafite_core.training.run_setup import resolve

    with pytest.raises(
        ConfigError, match=r"unknown source 'rule_oracle' \(LAFITE_LOAD_PLUGINS=nothing_here loads only"
    ):
        resolve(config_from_dict({"feedback": {"source": "rule_oracle"}}))


def test_missing_extra_is_reported_inactive(monkeypatch):
    from importlib import metadata

    from lafite_core import MissingExtra

    mod = types.ModuleType("lafite_fake_needs_extra")

    def fail():
        raise MissingExtra("fake_llm", "httpx", "openai")

    real = metadata.entry_points

    class EP:
        name, value, group = "fake_llm", "lafite_fake_needs_extra", "lafite"
        dist = types.SimpleNamespace(name="lafite-fake-llm", version="2.3.1")

        def load(self):
            fail()

    def eps(group=None, **kw):
        found = list(real(group=group, **kw))
        return found + [EP()] if group == "lafite" else found

    monkeypatch.setattr("lafite_core.plugins.entry_points", eps)
    assert mod
    pm = make_plugin_manager()
    (inactive,) = pm.lafite_inactive
    assert inactive.name == "fake_llm" and inactive.install == 'pip install "lafite[openai]"'
    from lafite_core.cli import plugins_report

    monkeypatch.setattr("lafite_core.cli.make_plugin_manager", lambda: pm)
    report = plugins_report()
    row = [p for p in report["plugins"] if p["name"] == "fake_llm"][0]
    assert row["status"] == "inactive" and "lafite[openai]" in row["install"]
    assert row["version"] == "lafite-fake-llm 2.3.1"  # the distribution that installed it


def test_lafite_plugins_cli(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "rule_oracle" in out and "active" in out and "sources: rule_oracle" in out
    assert main(["plugins", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert "rule_oracle" in data["sources"] and "lift" in data["tasks"]
    assert data["tools"] == ["distance"] and "every_k" in data["schedulers"]
    from importlib.metadata import version

    versions = {p["name"]: p["version"] for p in data["plugins"]}
    assert versions["core"] == versions["rule_oracle"] == f"lafite {version('lafite')}"


def test_console_script_installed():
    proc = subprocess.run([sys.executable, "-m", "lafite_core.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "train" in proc.stdout and "plugins" in proc.stdout


def test_trace_plugins_shows_hook_calls_with_pluggys_tracer():
    env = {**os.environ, "LAFITE_TRACE_PLUGINS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "plugins"], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0
    assert "register_feedback_sources [hook]\n    plugin: rule_oracle" in proc.stderr
    quiet = subprocess.run([sys.executable, "-m", "lafite_core.cli", "plugins"], capture_output=True, text=True)
    assert "[hook]" not in quiet.stderr


def test_plugins_lists_each_task_with_its_gym_id(capsys):
    assert main(["plugins", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["gym_ids"]["lift"] == "lafite/PandaLift-v0" and set(report["gym_ids"]) == set(report["tasks"])
    assert main(["plugins"]) == 0
    assert "lift (lafite/PandaLift-v0)" in capsys.readouterr().out
