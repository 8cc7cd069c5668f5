"""The bridge core against a Nano on a pty, through pyserial: the Python port of the firmware
and the host build of the C++ firmware (``nano`` is parametrised over both)."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import textwrap
import time

import pytest

from common.messages import Action
from services.bridge.motion import unmix
from sim.firmware_emulator import FirmwareEmulator, LineNoise, make_default_robot

# The PID hold tolerance stated in docs/serial-protocol.md and docs/bridge.md: with the paper's
# gains on the simulated robot (unstable pitch, 1 mm quantised noisy ToF), once settled the
# noise-free ToF distance stays within these bounds of the setpoint (measured with
# `python -m bench.bridge`: |bias| <= 0.3 mm, p95 <= 0.9 mm).
HOLD_SETTLE_S = 3.0
HOLD_MEAN_MM = 0.5
HOLD_P95_MM = 1.5


def _motion_samples(emu, t0):
    return [unmix(*s.motors) for s in list(emu.history) if s.t >= t0]


def test_action_sequence_runs_to_completion(nano, make_bridge):
    core, rec = make_bridge(nano.port)
    robot = nano.robot
    s0 = robot.s
    t0 = time.monotonic()
    plan = [("a-up", "UP", 0.003), ("a-left", "LEFT", 0.15), ("a-down", "DOWN", 0.003), ("a-right", "RIGHT", 0.15)]
    for aid, prim, mag in plan:
        core.submit(Action(id=aid, primitive=prim, magnitude=mag, duration_s=0.3))
    core.submit(Action(id="a-up", primitive="UP", magnitude=0.003))  # same id again
    for aid, _, _ in plan:
        rec.wait(aid, ("done", "failed"), timeout=10)
    for aid, _, _ in plan:
        assert rec.states_of(aid)[:1] == ["accepted"]
        assert rec.states_of(aid)[-2:] == ["running", "done"]
    assert rec.states_of("a-up").count("rejected") == 1
    assert "duplicate" in [s for s in rec.statuses if s.state == "rejected"][0].reason
    # The order of completion is the order of submission.
    done_order = [s.id for s in rec.statuses if s.state == "done"]
    assert done_order == [p[0] for p in plan]
    # The motors really ran each motion: vertical both ways, yaw both ways.
    m = _motion_samples(nano, t0)
    assert max(v for v, _, _ in m) > 0.2 and min(v for v, _, _ in m) < -0.2
    assert max(y for _, y, _ in m) > 0.2 and min(y for _, y, _ in m) < -0.2
    assert abs(robot.s - s0) < 0.003  # up then down by the same amount, open loop
    assert core.idle() and not nano.moving or abs(unmix(*nano.motors)[0]) < 1e-9
    assert rec.tofs and rec.tofs[-1].valid
    assert any(s.connected for s in rec.states)


def test_pid_holds_the_tof_setpoint(nano, make_bridge):
    t0 = time.monotonic()
    core, rec = make_bridge(nano.port, setpoint_m=0.018)  # not the firmware default of 20 mm
    time.sleep(HOLD_SETTLE_S + 2.5)
    h = [s for s in list(nano.history) if s.t > t0 + HOLD_SETTLE_S]
    truth = [s.truth_mm - 18.0 for s in h if s.truth_mm is not None]
    readings = [s.tof_mm - 18.0 for s in h if s.tof_mm is not None]
    assert len(truth) > 100
    p95 = sorted(abs(e) for e in truth)[int(0.95 * len(truth))]
    assert abs(statistics.mean(truth)) < HOLD_MEAN_MM, statistics.mean(truth)
    assert p95 < HOLD_P95_MM, p95
    assert abs(statistics.mean(readings)) < 1.0
    assert nano.robot.contact  # never tipped back off the stem
    state = rec.states[-1]
    assert state.connected and state.pid_setpoint_m == pytest.approx(0.018)


def _moving(emu) -> bool:
    return any(emu.motors)


def test_estop_stops_at_once_and_latches(nano, make_bridge):
    core, rec = make_bridge(nano.port)
    core.submit(Action(id="long", primitive="UP", duration_s=2.0))
    rec.wait("long", ("running",))
    assert nano.wait_for(lambda: abs(unmix(*nano.motors)[0]) > 0.3, 1.0)
    t = time.monotonic()
    core.estop(True, "test")
    assert nano.wait_for(lambda: not _moving(nano), 0.5)
    stopped = time.monotonic() - t
    assert rec.wait("long", ("failed",)).reason == "e-stop"
    core.submit(Action(id="while-estopped", primitive="UP", duration_s=0.2))
    assert rec.last("while-estopped").state == "rejected"
    time.sleep(0.3)
    assert not _moving(nano)  # the PID does not run under e-stop either
    core.estop(False)
    core.submit(Action(id="after", primitive="DOWN", duration_s=0.2))
    assert rec.wait("after", ("done", "failed")).state == "done"
    assert stopped < 0.5


BRIDGE_SCRIPT = textwrap.dedent("""
    import sys, threading, time
    from common.messages import Action
    from services.bridge.config import BridgeConfig, SerialConfig
    from services.bridge.core import BridgeCore, BridgeOutputs
    lock = threading.Lock()  # statuses come from two threads: keep each line whole
    def status(m):
        with lock:
            sys.stdout.write(m.state + "\\n")
            sys.stdout.flush()
    core = BridgeCore(BridgeConfig(serial=SerialConfig(port=sys.argv[1])), BridgeOutputs(status=status)).start()
    core.wait_ready(5)
    core.submit(Action(id="doomed", primitive="UP", duration_s=2.0))
    time.sleep(60)
""")


def test_watchdog_stops_motors_when_the_bridge_dies(nano):
    proc = subprocess.Popen([sys.executable, "-c", BRIDGE_SCRIPT, nano.port], stdout=subprocess.PIPE,
                            text=True, cwd=os.getcwd())
    try:
        for line in proc.stdout:  # accepted comes first, then running (or a reason to fail)
            assert line.strip() in ("accepted", "running"), line
            if line.strip() == "running":
                break
        assert nano.wait_for(lambda: abs(unmix(*nano.motors)[0]) > 0.3, 2.0)
        kill_t = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert nano.wait_for(lambda: not _moving(nano), 2.0)
        stop_t = [t for t in nano.motor_stops if t >= kill_t][0]
        # The last heartbeat left at most 50 ms before the kill; the watchdog is 250 ms (measured
        # by bench/bridge.py). The bound here only has to tell the watchdog from the end of the
        # 2 s action, with room for a loaded CI machine observing the stop late.
        assert stop_t - kill_t < 1.2
        assert stop_t - kill_t > 0.15  # it was the watchdog, not the end of the 2 s action
        time.sleep(0.3)
        assert not _moving(nano)
        if isinstance(nano, FirmwareEmulator):
            assert nano.core.mode == 3  # WATCHDOG
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_queued_actions_survive_unplugging(py_nano, make_bridge):
    core, rec = make_bridge(py_nano.port)
    py_nano.unplug()
    assert py_nano.wait_for(lambda: not core.link.connected, 2.0)
    core.submit(Action(id="q1", primitive="UP", duration_s=0.2))
    core.submit(Action(id="q2", primitive="DOWN", duration_s=0.2))
    time.sleep(0.3)
    assert rec.states_of("q1") == ["accepted"] and rec.states_of("q2") == ["accepted"]
    py_nano.plug()
    assert rec.wait("q1", ("done", "failed")).state == "done"
    assert rec.wait("q2", ("done", "failed")).state == "done"
    assert len(py_nano.core.started) == len(set(py_nano.core.started)) == 2
    assert core.stats.reconnects == 1


def test_short_unplug_during_action_completes_once(nano, make_bridge):
    core, rec = make_bridge(nano.port)
    core.submit(Action(id="through", primitive="UP", duration_s=1.2))
    rec.wait("through", ("running",))
    time.sleep(0.2)
    nano.unplug()
    time.sleep(0.08)  # shorter than the watchdog: the Nano keeps running the motion
    nano.plug()
    end = rec.wait("through", ("done", "failed"), timeout=10)
    assert end.state == "done", end.reason
    assert rec.states_of("through").count("running") == 1
    if isinstance(nano, FirmwareEmulator):
        assert nano.core.started.count(1) == 1


def test_long_unplug_during_action_fails_and_is_not_rerun(nano, make_bridge):
    core, rec = make_bridge(nano.port)
    core.submit(Action(id="cut", primitive="UP", duration_s=1.5))
    rec.wait("cut", ("running",))
    nano.unplug()
    t = time.monotonic()
    assert nano.wait_for(lambda: not _moving(nano), 1.0)  # watchdog, not the end of the motion
    assert time.monotonic() - t < 0.6
    time.sleep(0.2)
    nano.plug()
    end = rec.wait("cut", ("done", "failed"), timeout=10)
    assert end.state == "failed" and "watchdog" in end.reason
    time.sleep(0.3)
    assert not _moving(nano) or abs(unmix(*nano.motors)[0]) < 1e-9  # not re-run after reconnect
    core.submit(Action(id="next", primitive="DOWN", duration_s=0.2))
    assert rec.wait("next", ("done", "failed")).state == "done"
    if isinstance(nano, FirmwareEmulator):
        assert len(nano.core.started) == len(set(nano.core.started))


def test_nano_reset_during_action_is_reported_not_resent(nano, make_bridge):
    core, rec = make_bridge(nano.port)
    core.submit(Action(id="reset", primitive="LEFT", duration_s=1.5))
    rec.wait("reset", ("running",))
    nano.unplug()
    nano.plug(power_cycle=True)
    end = rec.wait("reset", ("done", "failed"), timeout=10)
    assert end.state == "failed" and "reset" in end.reason
    core.submit(Action(id="fresh", primitive="RIGHT", duration_s=0.2))
    assert rec.wait("fresh", ("done", "failed")).state == "done"
    if isinstance(nano, FirmwareEmulator):
        assert nano.core.started == [2]  # the new core only ever saw the fresh action


def test_noisy_line_never_runs_an_action_twice(make_bridge):
    emu = FirmwareEmulator(robot=make_default_robot(), noise=LineNoise(drop=0.03, dup=0.03, garbage=0.03, seed=3))
    with emu:
        core, rec = make_bridge(emu.port)
        ids = [f"n{i}" for i in range(6)]
        for i, aid in enumerate(ids):
            core.submit(Action(id=aid, primitive="UP" if i % 2 == 0 else "DOWN", duration_s=0.15))
        ends = [rec.wait(aid, ("done", "failed"), timeout=20) for aid in ids]
        assert len(emu.core.started) == len(set(emu.core.started))  # never twice
        assert sum(e.state == "done" for e in ends) >= 4
        assert emu.pty.noise.events > 10  # the line really was noisy
        assert core.link.parser.stats.bad_frames > 0


def test_garbage_on_the_line_neither_moves_nor_kills_the_nano(nano):
    import random

    import serial

    from services.bridge import protocol as P

    rng = random.Random(5)
    port = serial.serial_for_url(nano.port, baudrate=115200, timeout=0.05)
    try:
        for _ in range(40):
            port.write(bytes(rng.randrange(256) for _ in range(rng.randint(1, 200))))
        time.sleep(0.2)
        assert not _moving(nano)  # no valid host packet: the Nano stays in watchdog mode
        port.reset_input_buffer()
        seq = P.SeqCounter()
        parser = P.FrameParser()
        port.write(P.encode(P.Hello(P.PROTOCOL_VERSION, 77), seq()) + P.encode_packet(0x3E, seq(), b"\x01"))
        end, got = time.monotonic() + 2.0, []
        while time.monotonic() < end and not (any(isinstance(p.msg, P.HelloReply) for p in got)
                                              and any(isinstance(p.msg, P.Ack) for p in got)):
            got += parser.feed(port.read(4096))
        hello = [p.msg for p in got if isinstance(p.msg, P.HelloReply)]
        acks = [p.msg for p in got if isinstance(p.msg, P.Ack)]
        assert hello and hello[0].session == 77
        assert acks and acks[0].ref_type == 0x3E and acks[0].code == P.AckCode.UNKNOWN_TYPE
    finally:
        port.close()


def test_python_core_survives_random_input():
    import random

    from services.bridge import protocol as P
    from sim.firmware_emulator import FirmwareCore

    class Hal:
        t = 0
        out = bytearray()
        m = (0, 0, 0, 0)

        def millis(self):
            return self.t // 1000

        def micros(self):
            return self.t

        def tof_read_01mm(self):
            return 200

        def motors(self, m):
            self.m = m

        def stalled(self):
            return False

        def serial_write(self, data):
            self.out += data

    hal = Hal()
    core = FirmwareCore(hal)
    core.begin()
    rng = random.Random(11)
    for _ in range(3000):
        hal.t += 1000
        core.feed(bytes(rng.randrange(256) for _ in range(rng.randint(0, 30))))
        core.poll()
    assert core.mode == P.Mode.WATCHDOG and hal.m == (0, 0, 0, 0)  # nothing valid ever arrived
    assert core.parser.stats.bad_frames + core.parser.stats.overflows > 10
    assert len(core.parser._buf) <= P.MAX_FRAME


def test_stop_queue_limits_and_deadlines(py_nano, make_bridge):
    core, rec = make_bridge(py_nano.port, queue_size=2)
    core.submit(Action(id="long", primitive="UP", duration_s=2.0))
    rec.wait("long", ("running",))
    core.submit(Action(id="q1", primitive="DOWN", duration_s=0.2))
    core.submit(Action(id="q2", primitive="DOWN", duration_s=0.2))
    core.submit(Action(id="q3", primitive="DOWN", duration_s=0.2))
    assert rec.last("q3").state == "rejected" and "queue full" in rec.last("q3").reason
    core.submit(Action(id="late", primitive="UP", deadline_ns=time.time_ns() - 1))
    assert rec.last("late").state == "rejected" and "deadline" in rec.last("late").reason
    core.submit(Action(id="halt", primitive="STOP"))
    assert rec.wait("halt", ("done",)).state == "done"
    assert rec.wait("long", ("failed",)).reason == "stopped"
    assert rec.last("q1").state == "failed" and rec.last("q1").reason == "stopped by halt"
    assert py_nano.wait_for(lambda: abs(unmix(*py_nano.motors)[0]) < 1e-9, 0.5)
    assert core.idle()
    assert py_nano.core.started == [1]  # nothing queued ran after the STOP


def test_a_stall_of_the_whole_process_is_not_host_silence(py_nano, make_bridge):
    """The Python Nano shares its process with the host: when neither is scheduled (a numba
    compile, a loaded CI machine) the watchdog must not read that as a lost host. A real Nano's
    watchdog is tested above against a host that really died."""
    core, rec = make_bridge(py_nano.port)
    core.submit(Action(id="long", primitive="UP", duration_s=1.5))
    rec.wait("long", ("running",), timeout=5)
    old = sys.getswitchinterval()
    sys.setswitchinterval(2.0)  # no other thread runs while this one spins
    try:
        end = time.monotonic() + 0.45
        while time.monotonic() < end:
            pass
    finally:
        sys.setswitchinterval(old)
    rec.wait("long", ("done", "failed"), timeout=5)
    assert rec.states_of("long")[-1] == "done", [s.reason for s in rec.statuses if s.id == "long"]
    assert py_nano.stalls >= 1 and py_nano.core.mode != 3
