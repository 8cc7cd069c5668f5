"""The ToF plausibility gate of the pitch loop (``firmware/src/firmware.cpp`` ``pid_tick`` and its
port ``sim.firmware_emulator.FirmwareCore._pid_tick``): a reading that comes nearer than the stem
can in one tick (a stake, a string, a leaf stalk in the beam) is held, not chased; a real slow
change and a jump away are followed; a hold that lasts 500 ms is reported as
``Fault(TOF_IMPLAUSIBLE)``.

Both cores run on a simulated clock: the C++ one through ``firmware/build/host/trace_tool``, the
Python one behind a plain HAL, on the same ToF traces and the same host traffic."""

from __future__ import annotations

import random
import re
import subprocess
from pathlib import Path

import pytest

from common.motor_mix import unmix
from services.bridge import protocol as P
from sim.firmware_clock import Run
from sim.firmware_emulator import FirmwareParams, NativeFirmwareMissing, ensure_native_built, make_default_robot

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"


def _plant_run(trace_offset, ms_total: int, params: FirmwareParams = FirmwareParams(), d0: float = 25.0):
    """The unit tests' first-order pitch plant (distance rate 40 mm/s per full pitch command plus
    0.8 mm/s of drift) closed through the Python core; ``trace_offset(ms)`` is added to what the
    sensor reads. Returns (run, true distance per ms, pitch per ms)."""
    run, d = Run(params), d0
    dist, pitch = [], []
    for ms in range(ms_total):
        run.step(int(round((d + trace_offset(ms)) * 10.0)))
        d += 0.001 * (40.0 * run.pitch + 0.8)
        dist.append(d)
        pitch.append(run.pitch)
    return run, dist, pitch


def test_a_10mm_step_for_200ms_keeps_the_pitch_command():
    step = lambda ms: -10.0 if 4000 <= ms < 4200 else 0.0  # noqa: E731
    run, dist, pitch = _plant_run(step, 5000)
    before = pitch[3999]
    assert abs(dist[3999] - 20.0) < 0.5
    assert max(abs(p - before) for p in pitch[4000:4200]) < 0.05
    assert max(abs(x - 20.0) for x in dist[4000:5000]) < 0.5
    assert run.held_states >= 1 and not [f for f in run.faults if f[1] == P.FaultCode.TOF_IMPLAUSIBLE]
    # The same trace without the gate: the PID answers the step with most of its output.
    _, dist_open, pitch_open = _plant_run(step, 5000, FirmwareParams(tof_jump_01mm=60000))
    assert max(abs(p - before) for p in pitch_open[4000:4200]) > 0.5
    assert max(abs(x - 20.0) for x in dist_open[4000:5000]) > 2.0


def test_a_slow_real_change_is_followed():
    ramp = lambda ms: 0.0 if ms < 4000 else min(10.0, 10.0 * (ms - 4000) / 1000.0)  # noqa: E731
    run, dist, _ = _plant_run(ramp, 8000)
    assert abs(dist[-1] + 10.0 - 20.0) < 0.5  # the reading is back at the setpoint
    assert run.held_states == 0 and not run.faults


def test_a_long_hold_is_reported_once_and_goes_on():
    stake = lambda ms: -10.0 if 4000 <= ms < 7000 else 0.0  # noqa: E731
    run, dist, pitch = _plant_run(stake, 9000)
    faults = [f for f in run.faults if f[1] == P.FaultCode.TOF_IMPLAUSIBLE]
    assert len(faults) == 1
    ms, _, detail = faults[0]
    assert 4000 + 490 <= ms <= 4000 + 530  # 45 ticks of 11.1 ms
    assert 95 <= detail <= 105  # the implausible reading, 0.1 mm
    assert max(abs(x - 20.0) for x in dist[4000:9000]) < 1.0  # the support is never followed
    assert abs(dist[-1] - 20.0) < 0.5


def test_a_jump_away_is_followed_at_once():
    away = lambda ms: 8.0 if 4000 <= ms < 4300 else 0.0  # noqa: E731
    run, dist, _ = _plant_run(away, 4300)
    assert dist[4299] < 20.0 - 4.0  # the PID pitched in after the further reading
    assert run.held_states == 0


def test_the_stem_seen_again_near_the_setpoint_is_not_held():
    """After the reference was taken further away (a reading past the stem), the stem seen again
    7 mm nearer but at the setpoint is no jump towards a tip-off: it is followed at once; the
    same jump ending 10 mm below the setpoint is held."""
    for back, held in ((210, False), (100, True)):
        run = Run()
        for ms in range(3000):
            run.step(200)
        for ms in range(40):
            run.step(280)
        run.step(back)
        for ms in range(12):  # one control tick later
            run.step(back)
        assert (run.core.tof_held_ticks > 0) == held, back


def test_the_python_gate_matches_the_cpp_core():
    try:
        ensure_native_built()
    except NativeFirmwareMissing as exc:
        pytest.skip(f"cannot build the host firmware: {exc}")
    rng = random.Random(3)
    trace, d = [], 200
    for ms in range(12000):
        if ms % 11 == 0:  # a new reading per tick: noise, slow drift, steps, stakes, dropouts
            d = 200 + int(round(rng.gauss(0, 12))) + (ms // 3000) * 5
        v = d
        if 2000 <= ms < 2200 or 5000 <= ms < 6500:
            v = d - 100
        elif 8000 <= ms < 8100:
            v = P.TOF_INVALID
        elif 9000 <= ms < 9300:
            v = d + 80
        trace.append(v)
    r = subprocess.run([str(FIRMWARE / "build" / "host" / "trace_tool")], input="\n".join(map(str, trace)) + "\n",
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    cpp = [tuple(map(int, ln.split())) for ln in r.stdout.splitlines()]
    run = Run()
    py = []
    for v in trace:
        run.step(v)
        fault = next((c for (ms, c, _) in run.faults if ms == run.ms - 1), 0)
        py.append((run.hal.m[0], run.hal.m[2], fault))
    assert len(cpp) == len(py)
    for i, ((c0, c2, cf), (p0, p2, pf)) in enumerate(zip(cpp, py)):
        assert abs(c0 - p0) <= 1 and abs(c2 - p2) <= 1, (i, cpp[i], py[i])
        assert cf == pf, (i, cpp[i], py[i])
    assert sum(1 for *_, f in cpp if f == P.FaultCode.TOF_IMPLAUSIBLE) >= 1
    assert sum(1 for *_, f in cpp if f == P.FaultCode.TOF_INVALID) == 1


def test_gate_constants_match_the_firmware():
    header = (FIRMWARE / "src" / "firmware.h").read_text()
    proto = (FIRMWARE / "src" / "protocol.h").read_text()
    p = FirmwareParams()
    for name, value in (("kTofJump01mm", p.tof_jump_01mm), ("kTofHoldTicks", p.tof_hold_ticks)):
        m = re.search(rf"{name} = (\d+);", header)
        assert m and int(m.group(1)) == value, name
    assert re.search(rf"FAULT_TOF_IMPLAUSIBLE = {int(P.FaultCode.TOF_IMPLAUSIBLE)}\b", proto)
    assert re.search(rf"SF_TOF_HELD = {int(P.StateFlags.TOF_HELD)}\b", proto)


def test_the_simulated_robot_keeps_the_stem_through_a_stake_in_the_beam():
    """On ``SimRobot`` (unstable pitch, noisy 1 mm ToF) a support reading 10 mm nearer than the
    stem for 400 ms (a stake crossing the beam in a yaw), while the real distance sits at the
    setpoint, leaves the pitch where it was."""
    def hold(gate: int) -> tuple[float, float, bool]:
        robot = make_default_robot("bench_16mm", seed=0)
        run = Run(FirmwareParams(tof_jump_01mm=gate))
        pitches = []
        for ms in range(5000):
            d = robot.tof_distance_m()
            v = P.TOF_INVALID if d is None else int(round(d * P.TOF_UNITS_PER_M))
            if 3000 <= ms < 3400 and v != P.TOF_INVALID:
                v -= 100
            run.step(v)
            robot.step(0.001, *unmix(*run.hal.m))
            pitches.append(robot.pitch)
        ref = pitches[2999]
        return ref, max(abs(p - ref) for p in pitches[3000:5000]), robot.contact

    _ref, dev, contact = hold(FirmwareParams().tof_jump_01mm)
    assert dev < 0.05 and contact
    _ref, dev_open, _ = hold(60000)
    assert dev_open > 0.15  # without the gate the loop chases the support
