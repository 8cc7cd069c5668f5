"""The inspection's baseline: the best simple strategy, a fixed routine an operator could send.

Climb ``turn_every_m`` in steps of ``climb_step_m``, then turn a full circle round the stem in
equal steps of at most ``turn_step_rad``, and again, until the time budget is spent. Every side
of the stem is looked at once per ``turn_every_m`` of climb; nothing is chosen from the map. The
supervisor sends the actions on ``cmd/action`` itself (the planner has no goal and sends none)
and waits for each one's end on ``cmd/status``, as the planner does.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass
from typing import Callable, Iterator

from common.bus import ZenohBus
from common.errors import StembotError
from common.messages import Action, PlannerCause, now_ns


@dataclass
class BaselineConfig:
    """The routine's steps; the defaults match the mission's planner steps (0.5 s actions)."""

    climb_step_m: float = 0.006
    turn_every_m: float = 0.03
    turn_step_rad: float = math.pi / 4
    motion_s: float = 0.5
    action_timeout_s: float = 10.0        # an action whose end never comes counts as failed
    max_failures: int = 6                 # consecutive failed actions: the robot is stuck

    def __post_init__(self) -> None:
        if not (self.climb_step_m > 0 and self.turn_every_m >= self.climb_step_m):
            raise StembotError("the baseline needs climb_step_m > 0 and turn_every_m >= climb_step_m")
        if not 0 < self.turn_step_rad <= math.pi:
            raise StembotError("the baseline's turn step must be within (0, pi] rad")


def routine(cfg: BaselineConfig) -> Iterator[tuple[str, float]]:
    """(primitive, magnitude) for ever: a climb of ``turn_every_m``, then one full turn."""
    ups = max(1, round(cfg.turn_every_m / cfg.climb_step_m))
    turns = math.ceil(2 * math.pi / cfg.turn_step_rad - 1e-9)
    while True:
        for _ in range(ups):
            yield "UP", cfg.climb_step_m
        for _ in range(turns):
            yield "LEFT", 2 * math.pi / turns


class BaselineRoutine:
    """Sends ``routine`` on the bus until the budget is spent."""

    def __init__(self, cfg: BaselineConfig, radius_m: float = 0.0) -> None:
        self.cfg = cfg
        self.radius_m = radius_m if 0.0005 <= radius_m <= 0.05 else 0.0

    def run(self, bus: ZenohBus, keys, log, budget_s: float, tick: Callable[[], None],
            say: Callable[[str], None]) -> tuple[str, PlannerCause]:
        """(reason, cause): ``budget_exhausted`` when the time is spent, ``action_failed`` when
        the robot is stuck. ``log`` is the mission's (its ``statuses`` carry the actions' ends)."""
        pub = bus.publisher(keys.topic("cmd/action"), "command")
        t0 = time.monotonic()
        failures, sent, last_print = 0, 0, 0.0
        for primitive, magnitude in routine(self.cfg):
            tick()
            if time.monotonic() - t0 >= budget_s:
                return f"the time budget of {budget_s:g} s is spent after {sent} actions", PlannerCause.BUDGET_EXHAUSTED
            a = Action(id=f"base-{uuid.uuid4().hex[:8]}", primitive=primitive, magnitude=float(magnitude),
                       duration_s=self.cfg.motion_s, radius_m=self.radius_m if primitive != "UP" else 0.0,
                       stamp_ns=now_ns(), source="baseline")
            pub.put(a.encode())
            sent += 1
            end = self._wait(log, a.id, min(self.cfg.action_timeout_s, max(0.5, budget_s - (time.monotonic() - t0))))
            failures = 0 if end == "done" else failures + 1
            if failures >= self.cfg.max_failures:
                return f"{failures} actions in a row did not complete (last: {primitive}, {end})", PlannerCause.ACTION_FAILED
            if time.monotonic() - last_print >= 10.0:
                last_print = time.monotonic()
                say(f"{last_print - t0:5.0f} s: baseline, {sent} actions")
        raise AssertionError("the routine never ends")

    @staticmethod
    def _wait(log, action_id: str, timeout_s: float) -> str:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with log.lock:
                for _, s in reversed(log.statuses):
                    if s.id == action_id and s.state in ("done", "failed", "rejected"):
                        return s.state
            time.sleep(0.05)
        return "timeout"
