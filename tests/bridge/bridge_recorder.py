"""The bridge tests' recording outputs and config, in a module with a unique name: test modules
import them from here, since ``from conftest import`` resolves to whichever conftest loaded last."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from common.messages import ActionStatus
from services.bridge.config import ActionConfig, BridgeConfig, PidConfig, SerialConfig
from services.bridge.core import BridgeOutputs


@dataclass
class Recorder:
    statuses: list[ActionStatus] = field(default_factory=list)
    tofs: list = field(default_factory=list)
    states: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def outputs(self) -> BridgeOutputs:
        def status(m):
            with self.lock:
                self.statuses.append(m)

        def tof(m):
            with self.lock:
                self.tofs.append(m)

        def state(m):
            with self.lock:
                self.states.append(m)
        return BridgeOutputs(status=status, tof=tof, state=state)

    def states_of(self, action_id: str) -> list[str]:
        with self.lock:
            return [s.state for s in self.statuses if s.id == action_id]

    def last(self, action_id: str) -> ActionStatus | None:
        with self.lock:
            hits = [s for s in self.statuses if s.id == action_id]
        return hits[-1] if hits else None

    def wait(self, action_id: str, states: tuple[str, ...], timeout: float = 10.0) -> ActionStatus:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s = self.last(action_id)
            if s is not None and s.state in states:
                return s
            time.sleep(0.01)
        raise AssertionError(f"{action_id}: no {states} within {timeout} s; saw {self.states_of(action_id)}")


def bridge_config(port: str, setpoint_m: float = 0.020, **actions) -> BridgeConfig:
    a = dict(settle_s=0.05)
    a.update(actions)
    return BridgeConfig(serial=SerialConfig(port=port), actions=ActionConfig(**a), pid=PidConfig(setpoint_m=setpoint_m))
