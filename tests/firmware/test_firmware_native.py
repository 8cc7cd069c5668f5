"""The C++ firmware: its host-built unit tests, the parity of its PID with the Python port in
``sim/firmware_emulator.py``, and (where avr-g++ is installed) that the Nano image builds and fits."""

from __future__ import annotations

import random
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from common.motor_mix import mix
from sim.firmware_emulator import FirmwareParams, NativeFirmwareMissing, Pid, ensure_native_built

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"


@pytest.fixture(scope="module")
def built():
    try:
        ensure_native_built()
    except NativeFirmwareMissing as exc:
        pytest.skip(f"cannot build the host firmware: {exc}")
    return FIRMWARE / "build" / "host"


def test_cpp_unit_tests_pass(built):
    r = subprocess.run([str(built / "test_firmware")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(r"(\d+) checks, 0 failures", r.stdout)
    assert m and int(m.group(1)) > 150


def test_pid_port_matches_the_cpp_controller(built):
    rng = random.Random(7)
    lines, inputs = ["G 20 0.1 5"], []
    d = 25.0
    for i in range(3000):
        sp = 20.0 if i < 1500 else 16.0
        d += rng.gauss(0, 0.6) - 0.01 * (d - 21.0)
        if i % 400 == 0:
            d = rng.uniform(0.0, 60.0)  # jumps drive the output into saturation and back
        inputs.append((sp, round(d, 1)))
        lines.append(f"{sp} {round(d, 1)}")
    r = subprocess.run([str(built / "pid_tool")], input="\n".join(lines) + "\n", capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0
    cpp = [tuple(map(float, ln.split())) for ln in r.stdout.splitlines()]
    py = Pid(20, 0.1, 5)
    saturated = 0
    for (sp, meas), (out, integral, sat) in zip(inputs, cpp, strict=True):
        got = py.update(sp, meas)
        assert got == pytest.approx(out, abs=1e-3)
        assert py.integral == pytest.approx(integral, abs=1e-2)
        assert py.saturated == bool(sat)
        saturated += int(sat)
    assert saturated > 50  # the anti-windup path was exercised


def test_python_constants_match_the_firmware_header():
    header = (FIRMWARE / "src" / "firmware.h").read_text()
    p = FirmwareParams()
    for name, value in (("kTickUs", p.tick_us), ("kWatchdogMs", p.watchdog_ms), ("kStatePeriodMs", p.state_period_ms),
                        ("kMaxActionMs", p.max_action_ms), ("kTofLostTicks", p.tof_lost_ticks), ("kRing", p.ring)):
        m = re.search(rf"{name} = (\d+);", header)
        assert m and int(m.group(1)) == value, name


def test_motor_mix_saturates_per_motor():
    assert mix(600, 0, 0) == (600, 600, 600, 600)
    assert mix(0, 300, 0) == (300, -300, 300, -300)
    assert mix(0, 0, 200) == (200, 200, -200, -200)
    assert mix(900, 0, 300) == (1000, 1000, 600, 600)


@pytest.mark.skipif(shutil.which("avr-g++") is None, reason="avr-g++ not installed (apt install gcc-avr avr-libc)")
def test_avr_image_builds_and_fits_the_atmega328p():
    r = subprocess.run(["make", "-C", str(FIRMWARE), "avr"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    size = subprocess.run(["avr-size", str(FIRMWARE / "build" / "avr" / "stembot.elf")], capture_output=True, text=True)
    text, data, bss = map(int, size.stdout.splitlines()[1].split()[:3])
    assert text + data < 30 * 1024  # 32 KiB flash less the 2 KiB bootloader
    assert data + bss < 1536  # 2 KiB RAM, leaving room for the stack
