"""Is the robot getting anywhere? Small state machines the receding horizon asks each step.

* ``StuckMonitor``: actions that end ``done`` but do not move the robot (the simulator ignores a
  yaw while the robot is in a junction transition or has lost contact; a real robot slips or
  jams). Measured on SLAM poses after each action; a primitive that moved the robot less than a
  fraction of its commanded travel over a few actions in a row is reported, and the horizon bans
  it around that place (``Ban``) so the planner takes another way.
* ``Patience``: the best value of a score so far and how many steps since it last improved
  (the exploration's and the approach's budget are progress-based, not step counts alone).
* ``ApproachLatch``: a Schmitt trigger between "approach the mapped stem" and "plan": it
  approaches from off the map until within the lower threshold and plans until off the map
  again, so a start offset jittering between the two thresholds cannot flip it every step.

No I/O, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Ban:
    """Do not plan ``primitive`` from states within ``radius_m`` of ``point``: it was seen not to move the robot.

    ``normal`` (optional): only from states whose normal is within ``max_angle_deg`` of it. A stall
    on a protrusion blocks the wheels over a sector round the stem, not the whole stem: the far
    side of the same height stays open (the paper's Olea manoeuvre, yaw round the knot)."""

    point: tuple[float, float, float]
    primitive: str
    radius_m: float
    normal: tuple[float, float, float] | None = None
    max_angle_deg: float = 180.0

    def covers(self, p: np.ndarray, n: np.ndarray) -> bool:
        """Does the ban apply to a robot at contact point ``p`` with normal ``n``?"""
        if float(np.linalg.norm(np.asarray(p, float) - np.asarray(self.point, float))) > self.radius_m:
            return False
        return self.normal is None or float(np.dot(n, self.normal)) >= math.cos(math.radians(self.max_angle_deg))


@dataclass
class _Sample:
    primitive: str
    magnitude: float
    p: np.ndarray
    n: np.ndarray


class StuckMonitor:
    """Per completed action, the first measured pose after it; ``pose`` reports a primitive that,
    ``window`` times in a row, together moved the robot less than ``fraction`` of its commanded
    travel (metres of the contact point for UP/DOWN, radians of the normal for LEFT/RIGHT)."""

    def __init__(self, window: int, fraction: float) -> None:
        self.window, self.fraction = int(window), float(fraction)
        self.reset()

    def reset(self) -> None:
        self._pending: list[tuple[int, str, float]] = []  # (done stamp, primitive, magnitude)
        self._samples: deque[_Sample] = deque(maxlen=self.window + 1)
        self._base: tuple[np.ndarray, np.ndarray] | None = None

    def done(self, primitive: str, magnitude: float, stamp_ns: int) -> None:
        """An action ended (``done``); the next pose captured after ``stamp_ns`` shows its effect."""
        if primitive in ("UP", "DOWN", "LEFT", "RIGHT"):
            self._pending.append((int(stamp_ns), primitive, float(abs(magnitude))))

    def pose(self, stamp_ns: int, p: np.ndarray, n: np.ndarray) -> str | None:
        """A measured state (contact point, normal); the stuck primitive, or None."""
        p, n = np.asarray(p, float), np.asarray(n, float)
        if self._base is None and not self._pending:
            self._base = (p, n)
            return None
        ended = [x for x in self._pending if x[0] < stamp_ns]
        if not ended:
            return None
        self._pending = [x for x in self._pending if x[0] >= stamp_ns]
        for _, prim, mag in ended:
            self._samples.append(_Sample(prim, mag, p, n))
        return self._check()

    def _check(self) -> str | None:
        last = list(self._samples)[-self.window:]
        if len(last) < self.window or len({s.primitive for s in last}) != 1:
            return None
        before = list(self._samples)[-self.window - 1] if len(self._samples) > self.window else None
        p0, n0 = (before.p, before.n) if before is not None else (self._base or (None, None))
        if p0 is None:
            return None
        prim, end = last[-1].primitive, last[-1]
        commanded = sum(s.magnitude for s in last)
        if prim in ("UP", "DOWN"):
            moved = float(np.linalg.norm(end.p - p0))
        else:
            moved = float(math.acos(float(np.clip(np.dot(end.n, n0) / max(np.linalg.norm(end.n) * np.linalg.norm(n0),
                                                                          1e-12), -1.0, 1.0))))
        if commanded > 0 and moved < self.fraction * commanded:
            self._samples.clear()
            self._base = (end.p, end.n)
            return prim
        return None


class Patience:
    """The best (lowest) value seen and the steps since it improved by more than ``eps``."""

    def __init__(self, eps: float) -> None:
        self.eps = float(eps)
        self.best = math.inf
        self.since = 0

    def step(self, value: float) -> int:
        """Record one step at ``value``; returns the steps since the last improvement."""
        if value < self.best - self.eps:
            self.best, self.since = float(value), 0
        else:
            self.since += 1
        return self.since


class ApproachLatch:
    """Approach (climb towards mapped stem) or plan, with hysteresis: on when the start offset is
    above ``off_map_m`` (no start node), off when at or below ``on_map_m``, unchanged between."""

    def __init__(self, on_map_m: float, off_map_m: float, active: bool = True) -> None:
        self.on_map_m, self.off_map_m = float(on_map_m), float(off_map_m)
        self.active = bool(active)

    def update(self, offset_m: float) -> bool:
        """The robot's offset from mapped stem facing its way (inf: none); True: approach."""
        self.active = self.peek(offset_m)
        return self.active

    def peek(self, offset_m: float) -> bool:
        """What ``update`` would return, without changing the latch (a step planned ahead that
        may yet be declined)."""
        if offset_m > self.off_map_m:
            return True
        if offset_m <= self.on_map_m:
            return False
        return self.active
