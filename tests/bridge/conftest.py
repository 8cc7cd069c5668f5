"""Fixtures for the bridge tests: a Nano emulator (Python port or the host-built C++ firmware)
on a pty driving a simulated robot, and a bridge core with recording outputs."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import pytest

from common.messages import ActionStatus
from services.bridge.config import ActionConfig, BridgeConfig, PidConfig, SerialConfig
from services.bridge.core import BridgeCore, BridgeOutputs
from sim.firmware_emulator import (FirmwareEmulator, NativeFirmware, NativeFirmwareMissing,
                                   ensure_native_built, make_default_robot)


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


@pytest.fixture(scope="session")
def native_binary():
    try:
        return ensure_native_built()
    except NativeFirmwareMissing as exc:
        pytest.skip(f"host firmware cannot be built here: {exc}")


@pytest.fixture(params=["python", "native"])
def nano(request):
    """A started Nano emulator; ``nano.backend`` says which firmware runs behind the pty."""
    robot = make_default_robot()
    if request.param == "native":
        request.getfixturevalue("native_binary")
        emu = NativeFirmware(robot=robot, record_truth=True)
    else:
        emu = FirmwareEmulator(robot=robot, record_truth=True)
    emu.backend = request.param
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def py_nano():
    emu = FirmwareEmulator(robot=make_default_robot(), record_truth=True)
    emu.backend = "python"
    emu.start()
    yield emu
    emu.stop()


def bridge_config(port: str, setpoint_m: float = 0.020, **actions) -> BridgeConfig:
    a = dict(settle_s=0.05)
    a.update(actions)
    return BridgeConfig(serial=SerialConfig(port=port), actions=ActionConfig(**a), pid=PidConfig(setpoint_m=setpoint_m))


@pytest.fixture
def make_bridge():
    cores: list[BridgeCore] = []

    def make(port: str, setpoint_m: float = 0.020, **actions) -> tuple[BridgeCore, Recorder]:
        rec = Recorder()
        core = BridgeCore(bridge_config(port, setpoint_m, **actions), rec.outputs()).start()
        cores.append(core)
        assert core.wait_ready(5.0), "bridge did not reach the Nano"
        return core, rec

    yield make
    for c in cores:
        c.close()
