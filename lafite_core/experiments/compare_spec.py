"""A compare config (:mod:`lafite_core.experiments.compare`) as a declared option set: a
:class:`CompareSpec` of :class:`Arm` objects, read by :func:`load_compare` with
:func:`lafite_core.options.parse_options`. Its converters keep the messages these keys always had
(the value received, what was expected)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from lafite_core.config import ConfigError, load_config
from lafite_core.options import CONFIG, option, parse_options
from lafite_core.yaml_strict import load_yaml, yaml_error

_ARMS_EXPECTED = "expected a list of {name, set} mappings"


def _overrides(mapping: Any, where: str) -> list[str]:
    """A mapping of ``KEY: VALUE`` overrides as ``KEY=VALUE`` strings (``lafite train --set``)."""
    if mapping is None:
        return []
    if not isinstance(mapping, dict):
        raise ConfigError(f"{where}: expected a mapping of KEY: VALUE overrides, received {mapping!r}")
    return [
        f"{k}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}"
        for k, v in mapping.items()
    ]


@dataclass(frozen=True)
class Arm:
    """One teacher of a sweep: its name and the overrides that make it."""

    name: str
    """Its runs' directory: ``OUT/<name>/seed<seed>`` (unique in the sweep, no ``/``)."""
    set: list[str] = option(default_factory=list, convert=_overrides)
    """``KEY=VALUE`` overrides of the base config (a mapping in the file). In a :class:`CompareSpec`:
    the sweep's ``set``, then the arm's own, then ``--set``."""


def _arms(value: Any, path: str) -> list[Arm]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: {_ARMS_EXPECTED}, received {value!r}")
    arms: list[Arm] = []
    for i, arm in enumerate(value):
        where = f"{path}[{i}]"
        if not isinstance(arm, dict) or not isinstance(arm.get("name"), str):
            raise ConfigError(f"{where}: expected {{name: ..., set: {{...}}}}, received {arm!r}")
        parsed = parse_options(Arm, _in_check_order(arm, ("name", "set")), where, CONFIG)
        if parsed.name in {a.name for a in arms} or "/" in parsed.name:
            raise ConfigError(f"{where}.name: {parsed.name!r} is repeated or contains '/'")
        arms.append(parsed)
    return arms


def _seeds(value: Any, path: str) -> list[int]:
    if not isinstance(value, list) or not value or not all(isinstance(s, int) for s in value):
        raise ConfigError(f"{path}: expected a list of integers, received {value!r}")
    return value


def _base(value: Any, path: str) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ConfigError(f"{path}: expected the path of a config file, received {value!r}")
    return value


def _parallel(value: Any, path: str) -> int:
    if not isinstance(value, int) or value < 1:
        raise ConfigError(f"{path}: expected an integer >= 1, received {value!r}")
    return value


def _results(value: Any, path: str) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ConfigError(f"{path}: expected a directory path, received {value!r}")
    return value


@dataclass(frozen=True)
class CompareSpec:
    """A sweep: every :class:`Arm` trained on every seed, otherwise on identical setups."""

    base: str | None = option(None, convert=_base)
    """The config every arm overrides (``None``: the defaults). In the file, a path relative to
    the compare config's folder (or to the working directory, where no such file is there)."""
    seeds: list[int] = option(default_factory=lambda: [0], convert=_seeds)
    """``train.seed`` of each arm's runs (``--seeds`` replaces them)."""
    arms: list[Arm] = option(None, convert=_arms)
    """The teachers compared (required)."""
    parallel: int = option(1, convert=_parallel)
    """(arm, seed) runs trained at once in processes by the local executor."""
    results: str | None = option(None, convert=_results)
    """A directory that keeps every finished run's small files (``--results`` replaces it)."""

    def __post_init__(self) -> None:
        if self.arms is None:  # required (a file without it gets this message from _arms)
            raise ConfigError(f"arms: {_ARMS_EXPECTED}, received None")


@dataclass(frozen=True)
class _CompareFile(CompareSpec):
    """A compare config as written: a :class:`CompareSpec` whose arms hold only their own
    overrides, and ``set``: the overrides of every arm."""

    set: list[str] = option(default_factory=list, convert=_overrides)


_FILE_KEYS = ("seeds", "arms", "base", "set", "parallel", "results")
"""A compare config's keys, in the order they are checked."""


def _read(p: Path) -> Any:
    if not p.is_file():
        raise ConfigError(f"compare config {str(p)!r} not found")
    try:
        return load_yaml(p.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:  # with line and column, as a train config's error gives them
        raise ConfigError(f"{p}: {yaml_error(exc)}") from None


def _in_check_order(data: Any, order: tuple[str, ...], required: tuple[str, ...] = ()) -> Any:
    """A mapping's keys in the order they are checked: unknown ones first, sorted (the error names
    the first), then those of ``order``; a ``required`` key is there as null when missing, so that
    its error says what to write."""
    if not isinstance(data, dict):
        return data
    unknown = sorted((k for k in data if k not in order), key=str)
    known = [k for k in order if k in data or k in required]
    return {k: data.get(k) for k in [*unknown, *known]}


def load_compare(
    path: str | os.PathLike[str], overrides: list[str] | None = None, seeds: list[int] | None = None
) -> CompareSpec:
    """Read and validate a compare config; every (arm, seed) config is validated up front.

    ``overrides`` (``KEY=VALUE``, as ``lafite train --set``) apply to every arm after its own
    overrides; ``seeds`` replace the config's seeds."""
    p = Path(path)
    data = _read(p)
    if seeds and isinstance(data, dict):
        data = {**data, "seeds": list(seeds)}
    try:
        file = parse_options(_CompareFile, _in_check_order(data, _FILE_KEYS, ("arms",)), "", CONFIG)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    base = None
    if file.base is not None:
        cand = Path(file.base) if Path(file.base).is_absolute() else p.parent / file.base
        base = str(cand if cand.is_file() else Path(file.base))
        if not Path(base).is_file():
            raise ConfigError(f"base: {file.base}: no such config file (looked beside {p} and in {Path.cwd()})")
    arms = [Arm(a.name, [*file.set, *a.set, *(overrides or [])]) for a in file.arms]
    spec = CompareSpec(base=base, seeds=file.seeds, arms=arms, parallel=file.parallel, results=file.results)
    _check_runs(spec)
    return spec


def _check_runs(spec: CompareSpec) -> None:
    """Resolve every (arm, seed) config: a mistake fails now, not an hour into the sweep."""
    from lafite_core.plugins import make_plugin_manager
    from lafite_core.training.train import resolve

    pm = make_plugin_manager()
    for i, arm in enumerate(spec.arms):
        for seed in spec.seeds:
            try:
                resolve(load_config(spec.base, run_overrides(arm, seed)), pm)
            except ConfigError as exc:  # which arm: the same key may be set by several
                raise ConfigError(f"arms[{i}] {arm.name!r}, seed {seed}: {exc}") from None


def run_overrides(arm: Arm, seed: int) -> list[str]:
    """The overrides of the base config that make the run (``arm``, ``seed``)."""
    return [*arm.set, f"train.seed={seed}"]
