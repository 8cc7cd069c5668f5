"""Event counters: what a part counts (frames sent, gaps, resends...) and its service's
``ServiceInfo`` stats report, in one shape for every part."""

from __future__ import annotations

from typing import Any, ClassVar


class Counters:
    """Named event counts, each starting at 0, and ``last_error``, the newest error's text.

    A subclass lists its counts in ``NAMES`` (one line, no per-count boilerplate); the counts are
    plain attributes (``stats.sent += 1``) so counting costs what an attribute does. ``as_dict`` is
    what a service puts in its ``ServiceInfo`` stats.
    """

    NAMES: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **start: int) -> None:
        unknown = set(start) - set(self.NAMES)
        if unknown:
            raise TypeError(f"{type(self).__name__} has no count {sorted(unknown)}")
        for name in self.NAMES:
            setattr(self, name, start.get(name, 0))
        self.last_error = ""

    def error(self, name: str, exc: object) -> None:
        """Count one error under ``name`` and keep its text as ``last_error``."""
        setattr(self, name, getattr(self, name) + 1)
        self.last_error = str(exc)

    def as_dict(self) -> dict[str, Any]:
        """The counts and ``last_error``, as ``ServiceInfo`` stats publish them."""
        return {**{name: getattr(self, name) for name in self.NAMES}, "last_error": self.last_error}

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.as_dict() == self.as_dict()  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v!r}" for k, v in self.as_dict().items())
        return f"{type(self).__name__}({body})"
