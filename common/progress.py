"""A progress counter for long offline runs (SLAM, segmenting, mapping, exporting)."""

from __future__ import annotations

import sys
from typing import Any, Optional


# -- progress ---------------------------------------------------------------------------------------
class Progress:
    """A counter line on stderr for long inputs: ``label 12/211 frames``, rewritten in place on a
    terminal, a line every tenth of the way otherwise (logs stay short)."""

    def __init__(self, label: str, total: Optional[int] = None, stream: Any = None) -> None:
        self.label, self.total, self.n = label, total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._every = max(1, (total or 10) // 10)

    def step(self, k: int = 1) -> None:
        self.n += k
        if self.tty:
            print(f"\r{self._text()}", end="", file=self.stream, flush=True)
        elif self.n % self._every == 0 or self.n == self.total:
            print(self._text(), file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)
        elif self.n % self._every and self.n != self.total:
            print(self._text(), file=self.stream, flush=True)

    def _text(self) -> str:
        return f"{self.label} {self.n}/{self.total} frames" if self.total else f"{self.label} {self.n} frames"
