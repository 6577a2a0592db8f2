"""Writing files so that a reader never sees half of one: a temp file beside the target and a rename.

Every file a run, a sweep or a report writes whole (``config.yaml``, ``eval.json``, summaries,
archives, figures) goes through :func:`replace_atomic`, so a crash or ``kill -9`` mid-write leaves
the old file or the new one, never a mix.
"""

from __future__ import annotations

import os
import secrets
import threading
from collections.abc import Callable
from pathlib import Path


def replace_atomic(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Make ``path`` by ``write(temp)`` and a rename: never a half-written file, and two writers of
    one path (two sweeps into one directory) never rename each other's temp file.

    The temp file sits beside ``path`` with its suffix (``write`` may pick a format by it) and is
    named by process, thread and a random tag, not by ``mkstemp``, whose 0600 mode the file would keep.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}.{threading.get_ident()}.{secrets.token_hex(4)}"
    tmp = path.with_name(f".{path.name}.{tag}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temp file and a rename (:func:`replace_atomic`), synced."""

    def write(tmp: Path) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())

    replace_atomic(path, write)
