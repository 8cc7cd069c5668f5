"""Fixtures for the bridge tests: a Nano emulator (Python port or the host-built C++ firmware)
on a pty driving a simulated robot, and a bridge core with recording outputs."""

from __future__ import annotations

import pytest

from bridge_recorder import Recorder, bridge_config
from services.bridge.core import BridgeCore
from sim.firmware_emulator import (FirmwareEmulator, NativeFirmware, NativeFirmwareMissing,
                                   ensure_native_built, make_default_robot)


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
