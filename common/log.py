"""Structured logging: one line per event, ``key=value`` fields, optionally JSON.

``STEMBOT_LOG`` sets the level (default INFO), ``STEMBOT_LOG_JSON=1`` switches to JSON lines
for log collectors. Repeated warnings of one kind (a flood of bad messages) are rate-limited
by ``RateLimitedLog`` so a misbehaving publisher cannot fill a disk.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time


class _Formatter(logging.Formatter):
    def __init__(self, as_json: bool) -> None:
        super().__init__()
        self.as_json = as_json

    def format(self, record: logging.LogRecord) -> str:
        fields = getattr(record, "fields", {}) or {}
        if self.as_json:
            return json.dumps({"t": round(record.created, 3), "level": record.levelname.lower(),
                               "logger": record.name, "msg": record.getMessage(), **fields}, default=str)
        ts = time.strftime("%H:%M:%S", time.localtime(record.created)) + f".{int(record.msecs):03d}"
        extra = "".join(f" {k}={v}" for k, v in fields.items())
        text = f"{ts} {record.levelname[0]} {record.name}: {record.getMessage()}{extra}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


def setup_logging(level: str | None = None, as_json: bool | None = None) -> None:
    """Configure the root logger once per process (stderr)."""
    level = (level or os.environ.get("STEMBOT_LOG", "INFO")).upper()
    as_json = as_json if as_json is not None else os.environ.get("STEMBOT_LOG_JSON", "") in ("1", "true")
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(bool(as_json)))
    root.addHandler(handler)
    root.setLevel(getattr(logging, level, logging.INFO))


def log_event(logger: logging.Logger, level: int, msg: str, **fields: object) -> None:
    logger.log(level, msg, extra={"fields": fields})


class RateLimitedLog:
    """Log at most one message per ``period_s`` per kind, counting the ones it swallowed."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0) -> None:
        self.logger, self.period_s = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, kind: str, msg: str, **fields: object) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) >= self.period_s:
            n = self._suppressed.pop(kind, 0)
            if n:
                fields["suppressed"] = n
            self._last[kind] = now
            log_event(self.logger, logging.WARNING, msg, **fields)
        else:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
