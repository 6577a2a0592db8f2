"""The keys rsl-rl's runner reads from its config, read off rsl-rl's own source.

rsl-rl checks the algorithm's and the networks' settings against their constructors, but reads
the runner's own keys (``num_steps_per_env``, ``save_interval``, ...) from the dict by name, so a
misspelled one is silently ignored. :func:`runner_keys` finds every key read from the train config
in rsl-rl's code (``self.cfg[...]`` / ``self.cfg.get(...)`` in its runner and logger, ``cfg[...]`` in
its algorithms' ``construct_algorithm``) and in Lafite's runner, without importing rsl-rl, so the
accepted keys follow the installed version.

Example:
    >>> {"num_steps_per_env", "save_interval", "algorithm", "actor"} <= runner_keys()
    True
    >>> unknown_keys({"num_step_per_env": 16, "save_interval": 5})
    ['num_step_per_env']
"""

from __future__ import annotations

import ast
import functools
import importlib.util
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


def _keys_in(source: str) -> set[str]:
    keys = set()
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, ast.FunctionDef):
            continue
        bare = fn.name == "construct_algorithm"  # its ``cfg`` argument is the whole train config
        for node in ast.walk(fn):
            if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
                target, key = node.value, node.slice.value
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "get"
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                target, key = node.func.value, node.args[0].value
            else:
                continue
            if isinstance(key, str) and (ast.unparse(target) == "self.cfg" or (bare and ast.unparse(target) == "cfg")):
                keys.add(key)
    return keys


def _files() -> Iterable[Path]:
    spec = importlib.util.find_spec("rsl_rl")
    if spec is None or not spec.submodule_search_locations:
        return []
    root = Path(list(spec.submodule_search_locations)[0])
    here = Path(__file__).parent
    return [*sorted(root.rglob("*.py")), here / "runner.py", here / "ppo.py"]


@functools.cache
def runner_keys() -> frozenset[str]:
    """Every key the installed rsl-rl (and Lafite's runner) reads from ``train.rsl_rl``."""
    keys: set[str] = set()
    for path in _files():
        try:
            keys |= _keys_in(path.read_text(encoding="utf-8"))
        except (OSError, SyntaxError, UnicodeDecodeError):
            continue
    return frozenset(keys)


def unknown_keys(rsl_rl: Mapping[str, Any]) -> list[str]:
    """The keys of ``rsl_rl`` that nothing reads (empty where rsl-rl's source cannot be found)."""
    known = runner_keys()
    return sorted(k for k in rsl_rl if known and k not in known)
