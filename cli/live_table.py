"""The service table of ``stembot up``: what each service last said about itself, and how old that is.

Services publish their ``ServiceInfo`` every ``info_period_s`` (2 s), out of phase with the
screen's refresh, so the table keeps the latest info of each service between refreshes and
shows its age; a row is only marked stale (never blanked) once its info is older than a few
publish periods, and a service whose liveliness token went is marked down with what it last
said. ``LiveTable`` is pure (no bus, an injected clock): ``app/live_feed.py`` decodes the bus's
messages and calls ``on_info`` and ``on_alive``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import Callable

from cli.format import table
from common.messages import ServiceInfo

Clock = Callable[[], float]


@dataclass(frozen=True)
class LiveTableConfig:
    """How old an info may be before its row is marked stale."""

    publish_period_s: float = 2.0  # common.runtime.Service's info_period_s default
    stale_periods: float = 3.0     # one lost or late info is normal on a loaded host; three are not

    @property
    def stale_after_s(self) -> float:
        return self.publish_period_s * self.stale_periods


class Health(Enum):
    """A row's state, worst first when several apply."""

    DOWN = "DOWN"          # its liveliness token went (it exited, crashed, or lost the router)
    STARTING = "starting"  # expected or alive, but no info since it (re)started
    STALE = "STALE"        # alive, but its latest info is older than ``stale_after_s``
    UP = "up"


@dataclass(frozen=True)
class ServiceRow:
    """One service as the table shows it; ``info`` is its latest, kept however old."""

    name: str
    health: Health
    info: ServiceInfo | None
    age_s: float | None  # since that info arrived (receive time: hosts' clocks may differ)

    @property
    def pid(self) -> int | None:
        return self.info.pid if self.info else None

    def rates(self, kind: str) -> dict[str, float]:
        """``kind`` ``inputs`` or ``outputs``: topic -> rate (Hz) from the info, ``info`` itself left out."""
        stats = (self.info.stats.get(kind, {}) if self.info else {}) or {}
        return {_topic(k): float(v.get("rate_hz", 0.0)) for k, v in stats.items() if _topic(k) != "info"}


def _topic(key: str) -> str:
    """``stembot/<robot>/slam/pose`` -> ``slam/pose``; a topic name stays as it is."""
    parts = key.split("/")
    return "/".join(parts[2:]) if len(parts) > 2 and parts[0] == "stembot" else key


@dataclass
class _Entry:
    info: ServiceInfo | None = None
    info_at: float = 0.0
    alive: bool | None = None       # None: no liveliness sample yet
    restarted_at: float | None = None  # the token came back after going: older infos are the old process's


class LiveTable:
    """Latest ``ServiceInfo`` and liveliness per service; thread-safe (fed from bus callbacks)."""

    def __init__(self, config: LiveTableConfig | None = None, clock: Clock = time.monotonic,
                 expected: list[str] | tuple[str, ...] = ()) -> None:
        self.config = config or LiveTableConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self._entries: dict[str, _Entry] = {name: _Entry() for name in expected}

    def on_info(self, info: ServiceInfo) -> None:
        with self._lock:
            e = self._entries.setdefault(info.name, _Entry())
            e.info, e.info_at = info, self._clock()

    def on_alive(self, name: str, up: bool) -> None:
        with self._lock:
            e = self._entries.setdefault(name, _Entry())
            if up and e.alive is False:
                e.restarted_at = self._clock()
            e.alive = up

    def rows(self) -> list[ServiceRow]:
        now = self._clock()
        with self._lock:
            entries = sorted(self._entries.items())
        return [self._row(name, e, now) for name, e in entries]

    def _row(self, name: str, e: _Entry, now: float) -> ServiceRow:
        age = now - e.info_at if e.info is not None else None
        if e.alive is False:
            health = Health.DOWN
        elif e.info is None or (e.restarted_at is not None and e.info_at < e.restarted_at):
            health = Health.STARTING
        elif age is not None and age > self.config.stale_after_s:
            health = Health.STALE
        else:
            health = Health.UP
        return ServiceRow(name, health, e.info, age)

    def render(self) -> str:
        rows = self.rows()
        return render_rows(rows) if rows else "(waiting for services)"


def _rates_text(rates: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in rates.items())  # the column says Hz: rows stay short


def render_rows(rows: list[ServiceRow]) -> str:
    """The text table: a stale or down row keeps its pid and rates, its state column says why."""
    cells = []
    for r in rows:
        info = r.info
        cells.append({
            "service": r.name, "state": r.health.value, "pid": r.pid or "",
            "age_s": f"{r.age_s:.1f}" if r.age_s is not None else "",
            "errors": info.stats.get("errors", "") if info else "",
            "in (Hz)": _rates_text(r.rates("inputs")), "out (Hz)": _rates_text(r.rates("outputs")),
        })
    return table(cells, ["service", "state", "pid", "age_s", "errors", "in (Hz)", "out (Hz)"])
