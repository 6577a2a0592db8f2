"""JSON-lines records: :class:`FeedbackLog` writes ``feedback.jsonl``, :func:`read_jsonl` reads any of them.

Both are importable from :mod:`lafite_core.feedback.loop` too.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import IO, Any

log = logging.getLogger("lafite.feedback")


class FeedbackLog:
    """Append-only JSON lines, one object per query, flushed after every batch.

    Opened in append mode: an existing log is never truncated.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = open(self.path, "a", encoding="utf-8")

    def write(self, records: list[dict[str, Any]]) -> None:
        if self._fh is None:
            raise RuntimeError(f"feedback log {self.path} is closed")
        for rec in records:
            self._fh.write(json.dumps(rec, default=str) + "\n")
        self._fh.flush()

    def sync(self) -> None:
        """Flush and fsync what was written (before a checkpoint vouches for it)."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_jsonl(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a JSON-lines file; a torn last line (from a crash) is skipped with a warning."""
    rows = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                log.warning("%s: skipped a torn last line %d", path, i + 1)
                continue
            raise ValueError(f"{path}:{i + 1}: not valid JSON: {line[:80]!r}") from None
    return rows
