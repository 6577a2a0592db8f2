"""The import graph: lafite_core's modules import one way (no cycle, even counting imports inside
functions; ``TYPE_CHECKING`` imports do not count), the core imports no plugin, and no plugin imports
another plugin's package (docs/design.md, "Layers")."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PLUGINS = {
    "lafite_rule_oracle": "plugins/rule_oracle",
    "lafite_openai": "plugins/llm_openai",
    "lafite_vllm": "plugins/llm_vllm",
    "lafite_keyboard_human": "plugins/keyboard_human",
    "lafite_web_human": "plugins/web_human",
}


def _module(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def _imports(path: Path, module: str) -> set[str]:
    """Every module ``path`` imports, at any depth, outside ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    out = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    return out


def _graph(root: Path, package: str) -> dict[str, set[str]]:
    files = {_module(p, root, package): p for p in root.rglob("*.py")}
    return {m: {i for i in _imports(p, m) if i in files and i != m} for m, p in files.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_core_modules_import_one_way():
    graph = _graph(REPO / "lafite_core", "lafite_core")
    # a package's __init__ importing its own modules is the package, not a layer: leave it out
    graph = {m: {n for n in deps if not m.startswith(n + ".")} for m, deps in graph.items()}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_core_imports_no_plugin_and_plugins_only_the_core():
    for path in (REPO / "lafite_core").rglob("*.py"):
        hits = {
            i for i in _imports(path, _module(path, REPO / "lafite_core", "lafite_core")) if i.split(".")[0] in PLUGINS
        }
        assert not hits, f"{path.relative_to(REPO)} imports plugin package(s) {sorted(hits)}"
    for package, folder in PLUGINS.items():
        root = REPO / folder
        for path in root.rglob("*.py"):
            others = {i.split(".")[0] for i in _imports(path, _module(path, root, package))} & set(PLUGINS) - {package}
            assert not others, f"{path.relative_to(REPO)} imports another plugin's package: {sorted(others)}"


def test_modules_and_functions_stay_small():
    """No module over 400 lines, no function over 60, in lafite_core/ and plugins/ (split along jobs)."""
    big = []
    for root in (REPO / "lafite_core", REPO / "plugins"):
        for path in root.rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            where = path.relative_to(REPO)
            if len(text.splitlines()) > 400:
                big.append(f"{where}: {len(text.splitlines())} lines")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    size = node.end_lineno - node.lineno + 1
                    if size > 60:
                        big.append(f"{where}:{node.lineno} {node.name}(): {size} lines")
    assert not big, "split along jobs: " + "; ".join(big)


def test_a_saved_config_parses_without_torch_or_rsl_rl():
    """Reading a run's ``config.yaml`` (compare, reports, ``lafite eval``'s checks) is the config layer
    alone: a fresh interpreter that loads a shipped config has imported neither torch nor rsl-rl."""
    import subprocess
    import sys

    code = (
        "import sys; from lafite_core.config import load_config; load_config(sys.argv[1]); "
        "print(sorted(m for m in ('torch', 'rsl_rl') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code, str(REPO / "configs" / "lift_oracle.yaml")],
                         capture_output=True, text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
