"""Every ``lafite new-plugin --kind`` scaffold is clean: ruff passes, its own test passes, and it
imports only from ``lafite_core`` itself (the public API, docs/api.md)."""

import ast
import subprocess
import sys

import pytest

from lafite_core.scaffold import KINDS, new_plugin


@pytest.mark.parametrize("kind", KINDS)
def test_scaffold_is_ruff_clean_public_api_only_and_its_test_passes(tmp_path, kind):
    root = new_plugin(f"my_{kind}", kind, tmp_path)
    for cmd in (["ruff", "check", "."], ["ruff", "format", "--check", "."]):
        proc = subprocess.run([sys.executable, "-m", *cmd], cwd=root, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    for py in root.rglob("*.py"):
        for node in ast.walk(ast.parse(py.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lafite_core"):
                assert node.module == "lafite_core", f"{py.name} imports from {node.module}, not the public API"
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
        cwd=root,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin", "GIT_PYTHON_REFRESH": "quiet"},
    )
    assert proc.returncode == 0 and "passed" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.mark.parametrize(
    "name, kind, message",
    [
        ("rule_oracle", "parser", r"plugin name 'rule_oracle': an installed plugin is called 'rule_oracle' \(lafite"),
        ("core", "describer", r"an installed plugin is called 'core'"),
        ("budget", "scheduler", r"plugin name 'budget': scheduler 'budget' is registered already, by plugin 'core'"),
        ("distance", "tool", r"tool 'distance' is registered already, by plugin 'core'"),
        ("text_rules", "source", r"source 'text_rules' is registered already"),
    ],
)
def test_a_name_that_clashes_with_an_installed_one_is_refused_and_writes_nothing(
    tmp_path, monkeypatch, name, kind, message
):
    monkeypatch.setenv("LAFITE_LOAD_PLUGINS", "keyboard_human")  # what is installed counts, not what is loaded
    with pytest.raises(ValueError, match=message):
        new_plugin(name, kind, tmp_path)
    assert list(tmp_path.iterdir()) == []
    new_plugin("budget", "tool", tmp_path)  # a name is taken per kind: a tool may be called budget


def test_a_name_whose_package_is_installed_is_refused(tmp_path, monkeypatch):
    import importlib.metadata

    import lafite_core.scaffold as scaffold

    def installed(name):
        if name == "lafite-plugin-my-thing":  # e.g. an earlier scaffold of the same name, pip-installed
            return object()
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(scaffold, "distribution", installed)
    with pytest.raises(ValueError, match=r"the package lafite-plugin-my-thing is installed \(pip would replace it\)"):
        new_plugin("my_thing", "source", tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_plugin_that_does_not_load_is_named_as_unchecked(tmp_path, monkeypatch, capsys):
    import lafite_core.plugins as plugins

    real = plugins.make_plugin_manager
    missing = 'fancy needs torchvision: pip install "lafite-plugin-fancy[vision]"'

    def with_inactive(**kwargs):
        pm = real(**kwargs)
        pm.lafite_inactive = [
            plugins.InactivePlugin("fancy", missing, 'pip install "lafite-plugin-fancy[vision]"'),
            plugins.InactivePlugin("odd", "odd needs a GPU", "pip install odd-gpu"),
            plugins.InactivePlugin("llm_vllm", 'llm_vllm needs httpx: pip install "lafite[vllm]"', "x"),
        ]
        pm.lafite_versions.update({"fancy": "lafite-plugin-fancy 1.0", "llm_vllm": "lafite 0.1.0"})
        return pm

    monkeypatch.setattr(plugins, "make_plugin_manager", with_inactive)
    root = new_plugin("my_thing", "source", tmp_path)  # not refused: only the names that loaded are known
    assert root.is_dir()
    err = capsys.readouterr().err
    assert f"could not check the source names plugin 'fancy' registers: it does not load ({missing})\n" in err
    assert "plugin 'odd' registers: it does not load (odd needs a GPU); pip install odd-gpu to check them too" in err
    assert "llm_vllm" not in err  # lafite's own plugins register only their own (installed) names
    new_plugin("my_parser", "parser", tmp_path)  # a parser registers no name: nothing to check
    assert capsys.readouterr().err == ""
