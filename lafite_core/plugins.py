"""The plugin manager: built-in defaults, entry-point plugins (group ``lafite``), and a registry.

Example:
    >>> pm = make_plugin_manager()
    >>> registry = collect_registry(pm)
    >>> "lift" in registry.tasks and "every_k" in registry.schedulers
    True
"""

from __future__ import annotations

import importlib
import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

import pluggy

from lafite_core import hookspecs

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
    instead of failing, with the install command that fixes them.
    """
    pm = pluggy.PluginManager(ENTRY_POINT_GROUP)
    pm.add_hookspecs(hookspecs)
    for mod_name in _CORE_PLUGINS:
        pm.register(importlib.import_module(mod_name), name="core")
    inactive: list[InactivePlugin] = []
    if only is None and os.environ.get("LAFITE_LOAD_PLUGINS"):
        only = {n.strip() for n in os.environ["LAFITE_LOAD_PLUGINS"].split(",") if n.strip()}
    if load_entrypoints:
        for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            if only is not None and ep.name not in only:
                continue
            if pm.get_plugin(ep.name) is not None:
                continue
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
    return pm


class PluginError(Exception):
    """A plugin is broken in a way its author must fix (misspelt hook, duplicate name)."""


def _valid_hooks() -> dict[str, list[str]]:
    return {
        name: list(inspect.signature(fn).parameters)
        for name, fn in vars(hookspecs).items()
        if callable(fn) and hasattr(fn, "lafite_spec")
    }


def _check_plugin(pm: pluggy.PluginManager, plugin: object, name: str) -> None:
    valid = _valid_hooks()
    for attr in dir(plugin):
        if attr.startswith("_") or pm.parse_hookimpl_opts(plugin, attr) is None:
            continue
        if attr not in valid:
            raise PluginError(f"plugin {name!r} implements unknown hook {attr!r}; valid hooks are {sorted(valid)}")
        args = [a for a in inspect.signature(getattr(plugin, attr)).parameters if a != "self"]
        bad = [a for a in args if a not in valid[attr]]
        if bad:
            raise PluginError(
                f"plugin {name!r}: hook {attr!r} takes unknown argument(s) {bad}; valid arguments are {valid[attr]}"
            )


def register_plugin(pm: pluggy.PluginManager, plugin: object, name: str) -> None:
    """Register ``plugin`` (an entry point's module, or a test's fake) with errors that name it."""
    _check_plugin(pm, plugin, name)
    try:
        pm.register(plugin, name=name)
    except pluggy.PluginValidationError as exc:
        raise PluginError(f"plugin {name!r}: {str(exc).splitlines()[0]}") from None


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

    for kind in ("sources", "tasks", "tools", "schedulers"):
        hook_name = "register_feedback_sources" if kind == "sources" else f"register_{kind}"
        hook = getattr(pm.hook, hook_name)
        for impl in hook.get_hookimpls():  # registration order
            impl.function(register=collector(kind, pm.get_name(impl.plugin) or "?"))
    from lafite_core.panda_env import register_gym_envs

    register_gym_envs(reg.tasks.values())  # plugin tasks get gym ids too
    return reg
