"""The code behind a run: a hash per package of Lafite and its installed plugins, the library
versions that decide the physics and the learning, and the machine type (``code.json`` in every
run of a sweep).

The machine is part of a run's provenance: the same code, config and seed give the same run on one
CPU type, but the last bits of floating point differ between CPU types (numba compiles the physics
kernels for the host; torch picks SIMD kernels at run time), and a 200k-step run amplifies them
into a different run.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from lafite_core.atomic import write_atomic

VERSIONED = ("robosuite", "mujoco", "torch", "rsl-rl-lib", "stable-baselines3", "sb3-contrib", "gymnasium", "numpy")
"""The libraries whose versions :func:`code_fingerprint` records (they decide the physics and the learning)."""


def source_hash(root: Path) -> str:
    """A 12-hex-digit hash of one package folder (or a module's file): every file in it but
    ``__pycache__``, compiled ``.pyc`` / ``.pyo`` and dot-files, by path relative to ``root`` with
    line endings normalised, so the same code hashes the same wherever (and on whatever OS) it is
    installed; data files (a task's MJCF, a prompt) count as code."""

    digest = hashlib.sha256()
    files = [root] if root.is_file() else sorted(root.rglob("*"))
    for f in files:
        rel = Path(f.name) if f == root else f.relative_to(root)
        skip = f.suffix in (".pyc", ".pyo") or any(part == "__pycache__" or part.startswith(".") for part in rel.parts)
        if f.is_file() and not skip:
            digest.update(f"{rel.as_posix()}\0".encode() + f.read_bytes().replace(b"\r\n", b"\n") + b"\0")
    return digest.hexdigest()[:12]


def machine_fingerprint() -> dict[str, str]:
    """The machine type a run's floating point depends on: ``cpu`` (the model name from
    ``/proc/cpuinfo``, else :func:`platform.processor`), ``arch`` and ``simd`` (torch's CPU
    capability, e.g. ``AVX512``; empty without torch).

    >>> sorted(machine_fingerprint())
    ['arch', 'cpu', 'simd']
    """
    import platform

    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        simd = str(torch.backends.cpu.get_cpu_capability())
    except Exception:  # noqa: BLE001 - no torch, or one too old to say: the CPU name still tells
        simd = ""
    return {"cpu": cpu or platform.processor() or "unknown", "arch": platform.machine(), "simd": simd}


def machine_label(machine: dict[str, str] | None) -> str | None:
    """A machine type in one string, as ``code.json``'s ``machines`` lists it: the CPU and torch's
    SIMD level (two hosts that both say "Intel Xeon" may differ in it); ``None`` when unknown.

    >>> machine_label({"cpu": "AMD EPYC", "arch": "x86_64", "simd": "AVX2"})
    'AMD EPYC (AVX2)'
    """
    if not machine or not machine.get("cpu"):
        return None
    return f"{machine['cpu']} ({machine['simd']})" if machine.get("simd") else machine["cpu"]


def code_fingerprint() -> dict[str, Any]:
    """What code a run is trained with: ``packages``, the :func:`source_hash` of ``lafite_core`` and of
    each installed ``lafite`` entry point's module or package (``"not found"`` where it cannot be
    found); ``source``, one hash over those; ``versions``, of Lafite, Python and :data:`VERSIONED`;
    and ``machine`` (:func:`machine_fingerprint`).

    >>> fp = code_fingerprint()
    >>> import lafite_core, pathlib
    >>> fp["packages"]["lafite_core"] == source_hash(pathlib.Path(lafite_core.__file__).parent)
    True
    >>> len(fp["source"]), fp["versions"]["lafite"] == lafite_core.__version__
    (12, True)
    """
    import importlib.util
    import platform
    from importlib.metadata import PackageNotFoundError, entry_points, version

    import lafite_core
    from lafite_core.plugins import ENTRY_POINT_GROUP

    packages = {"lafite_core": source_hash(Path(lafite_core.__file__).parent)}
    for module in sorted({ep.module for ep in entry_points(group=ENTRY_POINT_GROUP)} - {"lafite_core"}):
        try:
            spec = importlib.util.find_spec(module)
        except (ImportError, ValueError):  # a parent package that is gone, a module without a spec
            spec = None
        if spec is not None and spec.submodule_search_locations:
            found = [source_hash(Path(d)) for d in spec.submodule_search_locations]  # every namespace portion
            packages[module] = (
                found[0] if len(found) == 1 else hashlib.sha256(" ".join(found).encode()).hexdigest()[:12]
            )
        elif spec is not None and spec.origin and Path(spec.origin).is_file():
            packages[module] = source_hash(Path(spec.origin))
        else:
            packages[module] = "not found"
    versions: dict[str, str | None] = {"lafite": lafite_core.__version__, "python": platform.python_version()}
    for dist in VERSIONED:
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            versions[dist] = None
    whole = hashlib.sha256("".join(f"{k}={v}\n" for k, v in sorted(packages.items())).encode()).hexdigest()[:12]
    return {"source": whole, "packages": packages, "versions": versions, "machine": machine_fingerprint()}


def record_code(out: Path) -> None:
    """Write ``out/code.json``: the :func:`code_fingerprint` of this attempt at the run, and in
    ``attempts`` the ``source`` of each attempt so far (a run resumed after a code change lists
    both). Provenance never stops a training: a fingerprint that fails is recorded as ``error``."""
    try:
        fp: dict[str, Any] = code_fingerprint()
    except Exception as exc:  # noqa: BLE001 - a record of what went wrong is the whole point here
        fp = {"source": None, "error": f"{type(exc).__name__}: {exc}"}
    attempts: list[Any] = []
    machines: list[Any] = []
    try:
        before = json.loads((out / "code.json").read_text())
        attempts = list(before.get("attempts", []))
        # attempts recorded before machines were: their machine is unknown
        machines = list(before.get("machines", [])) or [None] * len(attempts)
    except (OSError, ValueError, AttributeError):
        pass  # a first attempt (or an unreadable record, replaced)
    fp["attempts"] = [*attempts, fp["source"]]
    fp["machines"] = [*machines, machine_label(fp.get("machine"))]
    write_atomic(out / "code.json", json.dumps(fp, indent=2))
