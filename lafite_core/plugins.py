"""The plugin manager: built-in defaults, entry-point plugins (group ``lafite``), and a registry.

Example:
    >>> pm = make_plugin_manager()
    >>> registry = collect_registry(pm)
    >>> "lift" in registry.tasks and "every_k" in registry.schedulers
    True
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, entry_points
from importlib.metadata import version as dist_version
from typing import Any

import pluggy

from lafite_core import hookspecs
from lafite_core.envs.panda_env import register_gym_envs
from lafite_core.envs.tasks import BUILTIN_TASKS, TaskSpec

ENTRY_POINT_GROUP = "lafite"
_CORE_PLUGINS = ("lafite_core.builtin",)


@dataclass
class InactivePlugin:
    name: str
    reason: str
    install: str | None = None


@dataclass
class Registry:
    """Everything the plugins registered, by kind, with the plugin that registered each name."""

    sources: dict[str, Callable[..., Any]] = field(default_factory=dict)
    tasks: dict[str, Any] = field(default_factory=dict)
    tools: dict[str, Any] = field(default_factory=dict)
    schedulers: dict[str, Callable[..., Any]] = field(default_factory=dict)
    models: dict[str, Callable[..., Any]] = field(default_factory=dict)
    learners: dict[str, Any] = field(default_factory=dict)
    owners: dict[tuple[str, str], str] = field(default_factory=dict)

    def by_plugin(self, plugin: str) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for (kind, name), owner in self.owners.items():
            if owner == plugin:
                out.setdefault(kind, []).append(name)
        return out


def make_plugin_manager(load_entrypoints: bool = True, only: set[str] | None = None) -> pluggy.PluginManager:
    """Build a fresh plugin manager (no module-global state).

    Args:
        load_entrypoints: load the plugins installed under the ``lafite`` entry-point group.
        only: load only these entry-point plugins; default from ``LAFITE_LOAD_PLUGINS``
            (comma-separated), all when unset.

    Plugins whose optional dependency is missing are recorded in ``pm.lafite_inactive``
    instead of failing, with the install command that fixes them. ``pm.lafite_versions`` maps each
    plugin's name (``core`` included) to the distribution and version that installed it.
    """
    pm = pluggy.PluginManager(ENTRY_POINT_GROUP)
    pm.add_hookspecs(hookspecs)
    for mod_name in _CORE_PLUGINS:
        pm.register(importlib.import_module(mod_name), name="core")
    inactive: list[InactivePlugin] = []
    versions = {"core": _core_version()}
    if only is None and os.environ.get("LAFITE_LOAD_PLUGINS"):
        only = {n.strip() for n in os.environ["LAFITE_LOAD_PLUGINS"].split(",") if n.strip()}
    if load_entrypoints:
        for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            if only is not None and ep.name not in only:
                continue
            if pm.get_plugin(ep.name) is not None:
                continue
            dist = getattr(ep, "dist", None)  # the distribution that installed it
            versions[ep.name] = f"{dist.name} {dist.version}" if dist is not None else "unknown"
            try:
                plugin = ep.load()
            except ImportError as exc:
                install = None
                if exc.__class__.__name__ == "MissingExtra":
                    install = str(exc).split(": ", 1)[-1]
                inactive.append(InactivePlugin(ep.name, str(exc), install))
                continue
            register_plugin(pm, plugin, ep.name)
    pm.lafite_inactive = inactive  # type: ignore[attr-defined]
    pm.lafite_versions = versions  # type: ignore[attr-defined]
    _trace(pm)
    return pm


def _core_version() -> str:
    try:
        return f"lafite {dist_version('lafite')}"
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "lafite (not installed)"


class PluginError(Exception):
    """A plugin is broken in a way its author must fix (misspelt hook, duplicate name)."""


def _valid_hooks(pm: pluggy.PluginManager) -> list[str]:
    return sorted(name for name, caller in vars(pm.hook).items() if getattr(caller, "spec", None) is not None)


def register_plugin(pm: pluggy.PluginManager, plugin: object, name: str) -> None:
    """Register ``plugin`` (an entry point's module, or a test's fake) with errors that name it.

    pluggy checks the hook implementations: an argument a hook does not have fails at
    registration, a hook that does not exist at ``check_pending``. Both become one-line
    :class:`PluginError` messages naming the plugin and what is valid.
    """
    try:
        pm.register(plugin, name=name)
    except pluggy.PluginValidationError as exc:
        text = str(exc)
        hook = re.search(r"for hook '([^']+)'", text)
        args = re.search(r"Argument\(s\) \{([^}]*)\} are declared in the hookimpl", text)
        if hook and args:
            spec = getattr(pm.hook, hook.group(1)).spec
            bad = sorted(a.strip().strip("'") for a in args.group(1).split(","))
            raise PluginError(
                f"plugin {name!r}: hook {hook.group(1)!r} takes unknown argument(s) {bad}; "
                f"valid arguments are {list(spec.argnames)}"
            ) from None
        raise PluginError(f"plugin {name!r}: {' '.join(text.split())}") from None
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        pm.unregister(name=name)
        hook = re.search(r"unknown hook '([^']+)'", str(exc))
        what = f"implements unknown hook {hook.group(1)!r}" if hook else str(exc).splitlines()[0]
        raise PluginError(f"plugin {name!r} {what}; valid hooks are {_valid_hooks(pm)}") from None


def _trace(pm: pluggy.PluginManager) -> None:
    """``LAFITE_TRACE_PLUGINS=1``: pluggy's own tracing of every hook call, to stderr."""
    if os.environ.get("LAFITE_TRACE_PLUGINS", "") not in ("", "0"):
        pm.trace.root.setwriter(lambda text: print(text, end="", file=sys.stderr))
        pm.enable_tracing()


def collect_registry(pm: pluggy.PluginManager) -> Registry:
    """Call every ``register_*`` hook and gather the names; a name registered twice is an error."""
    reg = Registry()

    def collector(kind: str, plugin_name: str) -> Callable[..., None]:
        table: dict[str, Any] = getattr(reg, kind)

        def register(name_or_spec: Any, factory: Any = None) -> None:
            if factory is None:
                name, value = name_or_spec.name, name_or_spec
            else:
                name, value = name_or_spec, factory
            if name in table:
                first = reg.owners[(kind, name)]
                raise PluginError(
                    f"{kind[:-1]} {name!r} is registered by both plugin {first!r} and plugin {plugin_name!r}"
                )
            table[name] = value
            reg.owners[(kind, name)] = plugin_name

        return register

    hook_names = {"sources": "register_feedback_sources", "models": "register_feedback_models"}
    for kind in ("sources", "tasks", "tools", "schedulers", "models", "learners"):
        hook_name = hook_names.get(kind, f"register_{kind}")
        hook = getattr(pm.hook, hook_name)
        for impl in hook.get_hookimpls():  # registration order; called one by one to know each owner
            owner = pm.get_name(impl.plugin) or "?"
            pm.trace.root.get("hook")(hook_name, {"plugin": owner})  # shown with LAFITE_TRACE_PLUGINS
            impl.function(register=collector(kind, owner))
    register_gym_envs(reg.tasks.values())  # plugin tasks get gym ids too
    return reg


def get_task(name: str) -> TaskSpec:
    """The registered task ``name``: a built-in one, else one that an installed plugin registers.

    The plugins are collected only for a name that is not built in (which also gives their
    tasks gym ids). An unknown name raises ``ValueError`` listing the valid ones.

    Example:
        >>> get_task("lift").robosuite_env
        'Lift'
    """
    if name in BUILTIN_TASKS:
        return BUILTIN_TASKS[name]
    tasks = collect_registry(make_plugin_manager()).tasks
    if name not in tasks:
        raise ValueError(f"unknown task {name!r}; valid tasks are {sorted(tasks)}")
    return tasks[name]
