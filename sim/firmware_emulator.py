"""Emulators of the Arduino Nano on a pseudo-terminal, driving a simulated robot.

The bridge opens ``emulator.port`` with pyserial exactly as it opens ``/dev/ttyUSB0``: same
protocol (``services.bridge.protocol``), same timing (90 Hz ToF and PID, 250 ms watchdog), and the
motors move a ``sim.robot.SimRobot`` (or anything with its ``step`` / ``tof_distance_m`` /
``stalled`` interface), so the PID closes its loop on the simulated pitch.

Two backends with one interface (``start``, ``stop``, ``port``, ``motors``, ``unplug``, ``plug``,
``history``):

- ``FirmwareEmulator``: ``FirmwareCore``, a line-for-line Python port of ``firmware/src/firmware.cpp``
  (same PID, action, watchdog and e-stop logic), run by a thread in real time.
- ``NativeFirmware``: the host build of the C++ firmware itself (``firmware/build/host/
  stembot_fw_host``), which creates its own pty; this module is the other end of its plant
  channel (stdin/stdout lines, see ``firmware/host/main.cpp``).

``port`` is a stable symlink to the current pty (like udev's ``/dev/serial/by-id``): ``unplug``
closes the pty and removes the link, ``plug`` makes a new pty and points the link at it, so the
bridge's reconnect loop is tested against a device that really goes away and comes back.

When ``sim.robot`` is importable the default robot is a ``SimRobot`` on a bench stem; otherwise
``StandInRobot`` (a one-axis pitch model, documented below) keeps this module usable on its own.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import random
import select
import struct
import subprocess
import tempfile
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Protocol

from common.motor_mix import mix, unmix
from services.bridge import protocol as P

log = logging.getLogger("sim.firmware_emulator")

REPO = Path(__file__).resolve().parent.parent
NATIVE_BINARY = REPO / "firmware" / "build" / "host" / "stembot_fw_host"


class RobotLike(Protocol):
    """What the emulators drive (``sim.robot.SimRobot`` satisfies it)."""

    stalled: bool

    def step(self, dt: float, vertical: float, yaw: float, pitch: float) -> None: ...

    def tof_distance_m(self) -> float | None: ...


# ------------------------------------------------------------------------------------- params


@dataclass(frozen=True)
class FirmwareParams:
    """The firmware's compile-time constants (``firmware/src/firmware.h``); keep them equal."""

    tick_us: int = 11111           # 90 Hz control tick (paper)
    watchdog_ms: int = 250         # motors stop this long after the last host packet
    state_period_ms: int = 100     # motor/PID telemetry at 10 Hz
    max_action_ms: int = 5000      # longest single motion accepted
    tof_lost_ticks: int = 9        # 100 ms without a ToF reading raises a fault
    ring: int = 16                 # action ids remembered for de-duplication
    tof_jump_01mm: int = 40        # a reading this much nearer than the last accepted one is not the stem
    tof_hold_ticks: int = 45       # a hold this long (500 ms) is reported: Fault(TOF_IMPLAUSIBLE)
    out_limit: float = 255.0       # PID output limit, Arduino PWM counts
    kp: float = 20.0               # paper gains, per mm and per 90 Hz tick
    ki: float = 0.1
    kd: float = 5.0
    setpoint_mm: float = 20.0      # until the host sends its d_ToF
    fw_major: int = 1
    fw_minor: int = 0


# ------------------------------------------------------------------------------------- PID, mix


def _f32(x: float) -> float:
    """Round to binary32, as the AVR computes: keeps the port numerically close to the C++."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


class Pid:
    """Port of ``firmware/src/pid.h``: error in mm, output in PWM counts, gains per tick,
    derivative on the measurement, conditional integration plus an integral clamp."""

    def __init__(self, kp: float = 20.0, ki: float = 0.1, kd: float = 5.0, out_limit: float = 255.0):
        self.kp, self.ki, self.kd, self.limit = _f32(kp), _f32(ki), _f32(kd), out_limit
        self.reset()

    def set_gains(self, kp: float, ki: float, kd: float) -> None:
        self.kp, self.ki, self.kd = _f32(kp), _f32(ki), _f32(kd)
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self._prev: Optional[float] = None
        self.saturated = False
        self.last_error = 0.0
        self.last_out = 0.0

    def update(self, setpoint: float, measured: float) -> float:
        err = _f32(setpoint - measured)
        dmeas = 0.0 if self._prev is None else _f32(measured - self._prev)
        self._prev = measured
        p = _f32(self.kp * err)
        d = _f32(-self.kd * dmeas)
        trial = p + self.ki * (self.integral + err) + d
        pushes_further = (trial > self.limit and err > 0) or (trial < -self.limit and err < 0)
        if not pushes_further:
            self.integral = _f32(self.integral + err)
        if self.ki > 0:
            imax = self.limit / self.ki
            self.integral = _f32(min(max(self.integral, -imax), imax))
        out = _f32(p + self.ki * self.integral + d)
        self.saturated = out > self.limit or out < -self.limit
        out = min(max(out, -self.limit), self.limit)
        self.last_error, self.last_out = err, out
        return out


# ------------------------------------------------------------------------------------- core


class Hal(Protocol):
    def millis(self) -> int: ...
    def micros(self) -> int: ...
    def tof_read_01mm(self) -> int: ...
    def motors(self, m: tuple[int, int, int, int]) -> None: ...
    def stalled(self) -> bool: ...
    def serial_write(self, data: bytes) -> None: ...


class FirmwareCore:
    """Python port of ``fw::Firmware`` (``firmware/src/firmware.cpp``). ``feed`` takes received
    bytes (the C++ reads them inside ``poll``), ``poll`` runs the timers."""

    def __init__(self, hal: Hal, params: FirmwareParams = FirmwareParams(), boot_id: int = 0):
        self.hal, self.p = hal, params
        self.parser = P.FrameParser()
        self.pid = Pid(params.kp, params.ki, params.kd, params.out_limit)
        self.motors: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.boot_id = boot_id or random.getrandbits(32) or 1
        self._tx_seq = P.SeqCounter()
        self.session = 0
        self.host_seen = False
        self.last_host_ms = 0
        self.watchdog = True  # motors stay off until a host talks to us
        self.estop = False
        self.pid_enabled = True
        self.setpoint_mm = params.setpoint_mm
        self.running = False
        self.act_id, self.act_prim, self.act_effort, self.act_duration, self.act_start_ms = 0, 0, 0, 0, 0
        self.last_tick_us = 0
        self.last_state_ms = 0
        self.pitch_cmd = 0
        self.tof_valid = False
        self.tof_bad_ticks = 0
        self.tof_ref: Optional[int] = None  # the last accepted reading (0.1 mm)
        self.tof_held_ticks = 0
        self.pitch_avg = 0.0  # average pitch command of the accepted ticks (1/32 per tick)
        self.ring: list[list[int]] = [[0, 0, 0] for _ in range(params.ring)]  # id, state, reason
        self.ring_next = 0
        self.started: list[int] = []  # every action id this core began to execute (for tests)

    # -- loop
    def begin(self) -> None:
        self.last_tick_us = self.hal.micros()
        self.last_state_ms = self.hal.millis()
        self._apply_motors()
        self._send_fault(P.FaultCode.BOOT, 0)

    @property
    def mode(self) -> int:
        if self.estop:
            return P.Mode.ESTOP
        if self.watchdog:
            return P.Mode.WATCHDOG
        return P.Mode.ACTION if self.running else P.Mode.IDLE

    def feed(self, data: bytes) -> None:
        for raw in self.parser.feed_raw(data):
            self._handle(raw)

    def poll(self) -> None:
        now = self.hal.millis()
        if not self.watchdog and self.host_seen and now - self.last_host_ms > self.p.watchdog_ms:
            self._trip_watchdog(now)
        if self.running and now - self.act_start_ms >= self.act_duration:
            self._finish(P.ActionState.DONE, P.FailReason.NONE, now)
        if self.running and self.hal.stalled():
            self._finish(P.ActionState.FAILED, P.FailReason.STALL, now)
            self._send_fault(P.FaultCode.STALL, 0)
        us = self.hal.micros()
        if us - self.last_tick_us >= self.p.tick_us:
            lag = us - self.last_tick_us
            self.last_tick_us = us if lag > 2 * self.p.tick_us else self.last_tick_us + self.p.tick_us
            self._control_tick(now)
        if now - self.last_state_ms >= self.p.state_period_ms:
            self.last_state_ms = now
            self._send_state(now)

    def _control_tick(self, now_ms: int) -> None:
        d = self.hal.tof_read_01mm()
        self._send(P.Tof(now_ms & 0xFFFFFFFF, d, 1 if d == P.TOF_INVALID else 0))
        self.tof_valid = d != P.TOF_INVALID
        if self.tof_valid:
            self.tof_bad_ticks = 0
        elif self.tof_bad_ticks < 255:
            self.tof_bad_ticks += 1
            if self.tof_bad_ticks == self.p.tof_lost_ticks:
                self._send_fault(P.FaultCode.TOF_INVALID, self.p.tof_lost_ticks)
        pitch_action = self.running and self.act_prim in (P.Primitive.PITCH_OUT, P.Primitive.PITCH_IN)
        if self.estop or self.watchdog:
            self.pid.reset()
            self.pitch_cmd = 0
            self._forget_tof_ref()
        elif pitch_action:
            self.pitch_cmd = self.act_effort if self.act_prim == P.Primitive.PITCH_OUT else -self.act_effort
            self._forget_tof_ref()
        elif self.pid_enabled and self.tof_valid:
            self._pid_tick(d)
        else:
            self.pitch_cmd = 0
            self.pid.reset()
            self._forget_tof_ref()
        self._apply_motors()

    def _pid_tick(self, d: int) -> None:
        """The PID behind the plausibility gate: the stem cannot come nearer than
        ``tof_jump_01mm`` in one tick, so a bigger jump nearer (something in the beam, which would
        make the PID tip the body off) is held, not chased; a jump away is followed."""
        seeded = self.tof_ref is not None
        accept = (not seeded or d + self.p.tof_jump_01mm >= self.tof_ref
                  or _f32((d + self.p.tof_jump_01mm) / 10.0) >= self.setpoint_mm)  # and below the setpoint
        if accept:
            self.tof_ref = d
            self.tof_held_ticks = 0
            out = self.pid.update(self.setpoint_mm, _f32(d / 10.0))
            self.pitch_cmd = int(out * 1000.0 / 255.0)  # C++ truncates towards zero too
            self.pitch_avg = (_f32(self.pitch_avg + _f32(_f32(self.pitch_cmd - self.pitch_avg) * 0.03125))
                              if seeded else float(self.pitch_cmd))
            return
        self.tof_held_ticks = min(self.tof_held_ticks + 1, 255)
        if self.tof_held_ticks == self.p.tof_hold_ticks:  # a hold that lasts is reported, once
            self._send_fault(P.FaultCode.TOF_IMPLAUSIBLE, d)
        self.pitch_cmd = int(self.pitch_avg)  # the command that held the body, without the noise

    def _forget_tof_ref(self) -> None:
        self.tof_ref = None
        self.tof_held_ticks = 0

    def _apply_motors(self) -> None:
        v = y = 0
        if self.running and not self.estop and not self.watchdog:
            e = self.act_effort
            v = {P.Primitive.UP: e, P.Primitive.DOWN: -e}.get(self.act_prim, 0)
            y = {P.Primitive.LEFT: e, P.Primitive.RIGHT: -e}.get(self.act_prim, 0)
        p = 0 if (self.estop or self.watchdog) else self.pitch_cmd
        self.motors = mix(v, y, p)
        self.hal.motors(self.motors)

    def _finish(self, state: int, reason: int, now_ms: int) -> None:
        if not self.running:
            return
        self.running = False
        rec = self._find(self.act_id)
        if rec is not None:
            rec[1], rec[2] = state, reason
        self._send(P.ActionEvent(self.act_id, state, reason, min(now_ms - self.act_start_ms, 0xFFFF)))
        if state != P.ActionState.DONE:
            self.pitch_cmd = 0
        self._apply_motors()

    def _trip_watchdog(self, now_ms: int) -> None:
        self.watchdog = True
        self.pitch_cmd = 0
        self.pid.reset()
        self._finish(P.ActionState.FAILED, P.FailReason.WATCHDOG, now_ms)
        self._apply_motors()
        self._send_fault(P.FaultCode.WATCHDOG, min(now_ms - self.last_host_ms, 0xFFFF))

    def _find(self, id_: int) -> Optional[list[int]]:
        if id_ == 0:
            return None
        for rec in self.ring:
            if rec[0] == id_:
                return rec
        return None

    def _remember(self, id_: int, state: int, reason: int) -> None:
        self.ring[self.ring_next] = [id_, state, reason]
        self.ring_next = (self.ring_next + 1) % len(self.ring)

    def _handle(self, raw: P.RawPacket) -> None:
        if raw.type not in P.HOST_TO_NANO:
            self._ack(raw, P.AckCode.UNKNOWN_TYPE, 0)
            return
        try:
            msg = P.decode_message(raw)
        except P.BadBody:
            self._ack(raw, P.AckCode.BAD_ARG, 0)
            return
        now = self.hal.millis()
        self.host_seen = True
        self.last_host_ms = now
        if self.watchdog:
            self.watchdog = False
            self.pid.reset()
        if isinstance(msg, P.Heartbeat):
            return
        if isinstance(msg, P.Hello):
            if msg.session != self.session:
                self.ring = [[0, 0, 0] for _ in range(self.p.ring)]
                self.ring_next = 0
                self.session = msg.session
            self._send(P.HelloReply(P.PROTOCOL_VERSION, self.p.fw_major, self.p.fw_minor, self.boot_id,
                                    1 if self.estop else 0, self.session))
        elif isinstance(msg, P.ActionCmd):
            if (msg.id == 0 or msg.primitive > P.Primitive.PITCH_IN or msg.effort > 1000
                    or msg.duration_ms > self.p.max_action_ms):
                self._ack(raw, P.AckCode.BAD_ARG, msg.id)
            elif self._find(msg.id) is not None:
                self._ack(raw, P.AckCode.DUPLICATE, msg.id)
            elif self.estop:
                self._ack(raw, P.AckCode.ESTOP, msg.id)
            elif self.running:
                self._ack(raw, P.AckCode.BUSY, msg.id)
            else:
                self._remember(msg.id, P.ActionState.RUNNING, P.FailReason.NONE)
                self._ack(raw, P.AckCode.OK, msg.id)
                self.running = True
                self.started.append(msg.id)
                self.act_id, self.act_prim, self.act_effort = msg.id, msg.primitive, msg.effort
                self.act_duration, self.act_start_ms = msg.duration_ms, now
                self._send(P.ActionEvent(msg.id, P.ActionState.RUNNING, P.FailReason.NONE, 0))
                if msg.primitive == P.Primitive.STOP or msg.duration_ms == 0:
                    self._finish(P.ActionState.DONE, P.FailReason.NONE, now)
                else:
                    self._apply_motors()
        elif isinstance(msg, P.Stop):
            self._finish(P.ActionState.FAILED, P.FailReason.STOPPED, now)
            self._ack(raw, P.AckCode.OK, 0)
        elif isinstance(msg, P.EStop):
            if msg.engage:
                was = self.estop
                self.estop = True
                self.pitch_cmd = 0
                self.pid.reset()
                self._finish(P.ActionState.FAILED, P.FailReason.ESTOP, now)
                self._apply_motors()
                if not was:
                    self._send_fault(P.FaultCode.ESTOP, 1)
            else:
                self.estop = False
                self.pid.reset()
            self._ack(raw, P.AckCode.OK, 0)
        elif isinstance(msg, P.SetParams):
            ok = all(0 <= g < 1e4 for g in (msg.kp, msg.ki, msg.kd)) and 0 < msg.setpoint_mm < 255
            if not ok:
                self._ack(raw, P.AckCode.BAD_ARG, 0)
                return
            self.pid.set_gains(msg.kp, msg.ki, msg.kd)
            self._forget_tof_ref()
            self.setpoint_mm = _f32(msg.setpoint_mm)
            self.pid_enabled = bool(msg.flags & 1)
            self._ack(raw, P.AckCode.OK, 0)
        elif isinstance(msg, P.QueryAction):
            rec = self._find(msg.id)
            el = min(now - self.act_start_ms, 0xFFFF) if (rec and self.running and self.act_id == msg.id) else 0
            self._send(P.ActionEvent(msg.id, rec[1] if rec else P.ActionState.UNKNOWN,
                                     rec[2] if rec else P.FailReason.NONE, el))

    # -- output
    def _send(self, msg: P.Message) -> None:
        self.hal.serial_write(P.encode(msg, self._tx_seq()))

    def _ack(self, raw: P.RawPacket, code: int, id_: int) -> None:
        self._send(P.Ack(raw.type, raw.seq, code, id_))

    def _send_fault(self, code: int, detail: int) -> None:
        self._send(P.Fault(self.hal.millis() & 0xFFFFFFFF, code, detail))

    def _send_state(self, now_ms: int) -> None:
        flags = 0
        if not self.estop and not self.watchdog and self.pid_enabled and self.tof_valid:
            flags |= P.StateFlags.PID_ACTIVE
        if self.tof_valid:
            flags |= P.StateFlags.TOF_VALID
        if self.pid.saturated:
            flags |= P.StateFlags.PID_SATURATED
        if self.estop:
            flags |= P.StateFlags.ESTOP_LATCHED
        if self.tof_held_ticks > 0:
            flags |= P.StateFlags.TOF_HELD
        m = self.motors
        self._send(P.State(now_ms & 0xFFFFFFFF, self.mode, flags, self.act_id if self.running else 0,
                           m[0], m[1], m[2], m[3], int(self.pid.last_out), self.pid.last_error,
                           self.pid.integral, self.setpoint_mm))


# ------------------------------------------------------------------------------------- robots


class StandInRobot:
    """A one-axis stand-in for ``sim.robot.SimRobot``, used only when ``sim.robot`` is missing.

    Pitch theta (rad, + = body top away from the stem) moves at ``pitch_rate`` rad/s per unit
    pitch command, plus a gravity-like drift ``drift`` rad/s that tips the body back. The ToF
    sensor sits ``lever_m`` from the pivot: d = d0 + lever * sin(theta), with Gaussian noise.
    Vertical and yaw commands integrate into ``s`` (m) and ``angle`` (rad). Numbers are chosen
    like the real robot: 700:1 gearmotors give about 0.03 m/s on the wheels at full command.
    """

    def __init__(self, d0_m: float = 0.020, lever_m: float = 0.040, pitch_rate: float = 1.0,
                 drift: float = 0.02, speed_m_s: float = 0.03, yaw_rate: float = 0.8,
                 noise_m: float = 0.0003, theta0: float = 0.1, seed: int = 0):
        self.d0, self.lever, self.pitch_rate, self.drift = d0_m, lever_m, pitch_rate, drift
        self.speed, self.yaw_rate, self.noise = speed_m_s, yaw_rate, noise_m
        self.theta, self.s, self.angle = theta0, 0.0, 0.0
        self.stalled = False
        self._rng = random.Random(seed)

    def step(self, dt: float, vertical: float, yaw: float, pitch: float) -> None:
        self.theta += dt * (self.pitch_rate * pitch + self.drift)
        self.theta = min(max(self.theta, -0.6), 0.6)
        self.s += dt * self.speed * vertical
        self.angle += dt * self.yaw_rate * yaw

    def true_distance_m(self) -> float:
        return self.d0 + self.lever * math.sin(self.theta)

    def tof_distance_m(self) -> float | None:
        return self.true_distance_m() + self._rng.gauss(0.0, self.noise)


_WORLDS: dict[tuple[str, int], tuple[Any, Any]] = {}


def make_default_robot(plant: str = "bench_16mm", seed: int = 0, start: tuple | None = None) -> Any:
    """A ``SimRobot`` on ``plant`` when ``sim.robot`` exists, else a ``StandInRobot``.

    The plant and its ray-casting scene take seconds to build and never change, so they are
    built once per (plant, seed) and shared; every call returns a fresh robot on them."""
    try:
        from sim.plants import make_plant
        from sim.robot import SimRobot
        from sim.scene import make_scene
    except ImportError as exc:
        log.info("sim.robot not available (%s): using StandInRobot", exc)
        return StandInRobot(seed=seed)
    key = (plant, seed)
    if key not in _WORLDS:
        p = make_plant(plant, seed=seed)
        _WORLDS[key] = (p, make_scene(p, background=None))
    p, scene = _WORLDS[key]
    return SimRobot(p, start=start, seed=seed, scene=scene)


def true_tof_m(robot: Any) -> Optional[float]:
    """The noise-free ToF distance of a ``SimRobot`` (the ray to the first surface), or None
    when the robot does not expose its ray and scene."""
    ray, scene = getattr(robot, "tof_ray", None), getattr(robot, "scene", None)
    if ray is None or scene is None:
        d = getattr(robot, "true_distance_m", None)
        return d() if callable(d) else None
    origin, direction = ray()
    d, _label = scene.first_hit(origin, direction, 0.15)
    return d


# ------------------------------------------------------------------------------------- pty


def _default_link() -> str:
    d = tempfile.mkdtemp(prefix="stembot-nano-")
    return os.path.join(d, "nano")


def _point_link(link: str, target: str) -> None:
    tmp = f"{link}.tmp{os.getpid()}"
    if os.path.lexists(tmp):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, link)


@dataclass
class LineNoise:
    """Faults injected on the emulated serial line, each per frame written or chunk read:
    ``drop`` loses one byte, ``dup`` repeats one byte, ``garbage`` inserts random bytes."""

    drop: float = 0.0
    dup: float = 0.0
    garbage: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self.events = 0

    def apply(self, data: bytes) -> bytes:
        if not data or not (self.drop or self.dup or self.garbage):
            return data
        b = bytearray(data)
        r = self._rng
        if r.random() < self.drop:
            del b[r.randrange(len(b))]
            self.events += 1
        if b and r.random() < self.dup:
            i = r.randrange(len(b))
            b.insert(i, b[i])
            self.events += 1
        if r.random() < self.garbage:
            i = r.randrange(len(b) + 1)
            b[i:i] = bytes(r.randrange(256) for _ in range(r.randint(1, 12)))
            self.events += 1
        return bytes(b)


class PtyPort:
    """A pseudo-terminal whose slave side is the Nano's serial port, behind a stable symlink.

    The slave is set raw (no echo, no line discipline) and kept open by us, so the master never
    reads EIO while no host is attached; bytes written while nobody listens are flushed by the
    host when it opens the port (the bridge does ``reset_input_buffer``)."""

    def __init__(self, link: Optional[str] = None, noise: Optional[LineNoise] = None):
        self.link = link or _default_link()
        self.master = self.slave = -1
        self.name = ""
        self.noise = noise

    @property
    def plugged(self) -> bool:
        return self.master >= 0

    def plug(self) -> None:
        self.unplug()
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        _point_link(self.link, self.name)

    def unplug(self) -> None:
        if os.path.lexists(self.link):
            os.unlink(self.link)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def read(self) -> bytes:
        if self.master < 0:
            return b""
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""
        return self.noise.apply(data) if self.noise else data

    def write(self, data: bytes) -> None:
        if self.master < 0:
            return  # unplugged: the bytes go nowhere, like a UART without a cable
        if self.noise:
            data = self.noise.apply(data)
        try:
            os.write(self.master, data)
        except (BlockingIOError, OSError):
            pass  # pty buffer full: drop the frame, the protocol tolerates lost frames


# ------------------------------------------------------------------------------------- runners


@dataclass
class Sample:
    """One control tick as the emulator saw it (for tests and benches)."""

    t: float                       # monotonic seconds
    motors: tuple[int, int, int, int]
    tof_mm: Optional[float]
    mode: int
    setpoint_mm: float
    truth_mm: Optional[float] = None  # noise-free distance, when record_truth is on


class _Base:
    """What both backends share: the robot, its stepping, the history, the stop records."""

    def __init__(self, robot: Any = None, history: int = 20000, record_truth: bool = False):
        self.robot = robot if robot is not None else make_default_robot()
        self.record_truth = record_truth
        self.history: collections.deque[Sample] = collections.deque(maxlen=history)
        self.motors: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.motor_stops: list[float] = []  # monotonic times at which the motors went to zero
        self._last_step = time.monotonic()
        self._lock = threading.RLock()

    @property
    def lock(self) -> threading.RLock:
        """Held while the robot is stepped: take it to read a consistent robot state."""
        return self._lock

    def _step_robot(self, now: float) -> None:
        with self._lock:
            dt = now - self._last_step
            self._last_step = now
            if dt > 0:
                self.robot.step(min(dt, 0.05), *unmix(*self.motors))

    def _set_motors(self, m: tuple[int, int, int, int], now: float) -> None:
        self._step_robot(now)
        if any(self.motors) and not any(m):
            self.motor_stops.append(now)
        self.motors = tuple(m)  # type: ignore[assignment]

    def _tof_01mm(self) -> int:
        d = self.robot.tof_distance_m()
        if d is None or not math.isfinite(d) or d < 0 or d * P.TOF_UNITS_PER_M >= P.TOF_INVALID:
            return P.TOF_INVALID
        return int(round(d * P.TOF_UNITS_PER_M))

    def _truth_mm(self) -> Optional[float]:
        if not self.record_truth:
            return None
        d = true_tof_m(self.robot)
        return None if d is None else d * 1000.0

    @property
    def moving(self) -> bool:
        return any(self.motors)

    def wait_for(self, pred: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.005)
        return pred()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class FirmwareEmulator(_Base):
    """The Python firmware core on a pty, in a real-time thread, driving ``robot``."""

    def __init__(self, robot: Any = None, link: Optional[str] = None,
                 params: FirmwareParams = FirmwareParams(), history: int = 20000, record_truth: bool = False,
                 noise: Optional[LineNoise] = None):
        super().__init__(robot, history, record_truth)
        self.params = params
        self.pty = PtyPort(link, noise)
        self._t0 = time.monotonic()
        self._running = False
        self._thread: Optional[threading.Thread] = None
        self.stalls = 0  # loop gaps excused from the watchdog (see ``_excuse_stall``)
        self.core = self._new_core()

    # Hal for the core
    def millis(self) -> int:
        return int((time.monotonic() - self._t0) * 1000)

    def micros(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6)

    def tof_read_01mm(self) -> int:
        self._step_robot(time.monotonic())
        d = self._tof_01mm()
        self._last_tof = d
        return d

    def motors_out(self, m: tuple[int, int, int, int]) -> None:
        now = time.monotonic()
        self._set_motors(m, now)
        if self._in_tick:
            tof = None if self._last_tof == P.TOF_INVALID else self._last_tof / 10.0
            self.history.append(Sample(now, tuple(m), tof, self.core.mode, self.core.setpoint_mm,
                                       self._truth_mm()))

    def stalled(self) -> bool:
        return bool(getattr(self.robot, "stalled", False))

    def serial_write(self, data: bytes) -> None:
        self.pty.write(data)

    def _new_core(self) -> FirmwareCore:
        self._in_tick = False
        self._last_tof = P.TOF_INVALID
        hal = _HalAdapter(self)
        core = FirmwareCore(hal, self.params)
        return core

    @property
    def port(self) -> str:
        return self.pty.link

    def start(self) -> "FirmwareEmulator":
        self.pty.plug()
        self.core.begin()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="nano-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread:
            self._thread.join(2.0)
        self.pty.unplug()
        try:
            os.rmdir(os.path.dirname(self.pty.link))
        except OSError:
            pass

    def unplug(self) -> None:
        """Pull the cable: the pty goes away; the Nano keeps running (its watchdog will trip)."""
        with self._lock:
            self.pty.unplug()

    def plug(self, power_cycle: bool = False) -> None:
        """Plug the cable back (a new pty behind the same link). ``power_cycle`` also resets the
        Nano, as a USB Nano does when it loses power or the host toggles DTR: new boot id, all
        state lost."""
        with self._lock:
            if power_cycle:
                self.core = self._new_core()
                self.core.begin()
            self.pty.plug()

    # A real Nano runs on its own chip; this thread shares a process (and the GIL) with the host.
    # A gap in this loop far beyond its 1 ms period means the process was not scheduled, and the
    # host was not either: that silence is the emulator's, so it does not count to the watchdog.
    STALL_S = 0.05

    def _excuse_stall(self, gap_s: float) -> None:
        if gap_s > self.STALL_S and self.core.host_seen:
            self.core.last_host_ms += int(gap_s * 1000)
            self.stalls += 1

    def _loop(self) -> None:
        last = time.monotonic()
        while self._running:
            with self._lock:
                fd = self.pty.master
            try:
                if fd >= 0:
                    select.select([fd], [], [], 0.001)
                else:
                    time.sleep(0.001)
            except (OSError, ValueError):
                time.sleep(0.001)  # the fd closed under us (unplug): next round
            now = time.monotonic()
            with self._lock:
                self._excuse_stall(now - last)
                last = now
                data = self.pty.read()
                if data:
                    self.core.feed(data)
                self._in_tick = True
                self.core.poll()
                self._in_tick = False


class _HalAdapter:
    """Binds the emulator's methods under the names the core expects (``Hal`` protocol)."""

    def __init__(self, emu: FirmwareEmulator):
        self._e = emu

    def millis(self) -> int:
        return self._e.millis()

    def micros(self) -> int:
        return self._e.micros()

    def tof_read_01mm(self) -> int:
        return self._e.tof_read_01mm()

    def motors(self, m: tuple[int, int, int, int]) -> None:
        self._e.motors_out(m)

    def stalled(self) -> bool:
        return self._e.stalled()

    def serial_write(self, data: bytes) -> None:
        self._e.serial_write(data)


class NativeFirmwareMissing(RuntimeError):
    """The host build of the C++ firmware is not there and cannot be built here."""


def ensure_native_built(target: str = "all") -> Path:
    """Build the host firmware with ``make -C firmware`` (a no-op when up to date); returns the
    binary's path. ``NativeFirmwareMissing`` with make's output when it cannot be built."""
    try:
        r = subprocess.run(["make", "-C", str(REPO / "firmware"), target], capture_output=True, text=True,
                           timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NativeFirmwareMissing(f"cannot run make: {exc}") from None
    if r.returncode != 0:
        raise NativeFirmwareMissing(f"make -C firmware {target} failed:\n{r.stdout}\n{r.stderr}")
    return NATIVE_BINARY


class NativeFirmware(_Base):
    """The host build of the C++ firmware (same core as the Nano) on its own pty, with this
    process as its plant: motor lines in, ToF lines out, once per 90 Hz tick."""

    def __init__(self, robot: Any = None, link: Optional[str] = None, binary: Path | str = NATIVE_BINARY,
                 history: int = 20000, record_truth: bool = False):
        super().__init__(robot, history, record_truth)
        self.binary = Path(binary)
        if not self.binary.exists():
            raise NativeFirmwareMissing(f"{self.binary} not found: run `make -C firmware`")
        self.link = link or _default_link()
        self.proc: Optional[subprocess.Popen] = None
        self.pty_name = ""
        self._plugged = threading.Event()
        self._thread: Optional[threading.Thread] = None

    @property
    def port(self) -> str:
        return self.link

    def start(self) -> "NativeFirmware":
        self.proc = subprocess.Popen([str(self.binary), "--link", self.link], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, bufsize=0)
        self._thread = threading.Thread(target=self._loop, name="nano-native", daemon=True)
        self._thread.start()
        if not self._plugged.wait(5.0):
            self.stop()
            raise RuntimeError("host firmware did not report its pty")
        return self

    def _cmd(self, line: str) -> None:
        if self.proc and self.proc.stdin and self.proc.poll() is None:
            try:
                self.proc.stdin.write(line.encode() + b"\n")
            except (BrokenPipeError, OSError):
                pass

    def stop(self) -> None:
        self._cmd("Q")
        if self.proc:
            try:
                self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._thread:
            self._thread.join(2.0)
        if os.path.lexists(self.link):
            os.unlink(self.link)
        try:
            os.rmdir(os.path.dirname(self.link))
        except OSError:
            pass

    def unplug(self) -> None:
        self._plugged.clear()
        self._cmd("U")
        end = time.monotonic() + 2.0
        while os.path.lexists(self.link) and time.monotonic() < end:
            time.sleep(0.002)

    def plug(self, power_cycle: bool = False) -> None:
        """Plug back. ``power_cycle`` restarts the firmware process (new boot id, state lost)."""
        if power_cycle:
            self._cmd("Q")
            if self.proc:
                self.proc.wait(2.0)
            if self._thread:
                self._thread.join(2.0)
            self._plugged.clear()
            self.start()
            return
        self._cmd("P")
        if not self._plugged.wait(2.0):
            raise RuntimeError("host firmware did not re-plug")

    def _loop(self) -> None:
        assert self.proc and self.proc.stdout
        for raw in self.proc.stdout:
            parts = raw.split()
            if not parts:
                continue
            now = time.monotonic()
            if parts[0] == b"PTY":
                self.pty_name = parts[1].decode()
                self._plugged.set()
            elif parts[0] == b"M" and len(parts) == 6:
                m = tuple(int(x) for x in parts[2:6])
                self._set_motors(m, now)  # type: ignore[arg-type]
                d = self._tof_01mm()
                stalled = 1 if getattr(self.robot, "stalled", False) else 0
                self._cmd(f"T {d} {stalled}")
                tof = None if d == P.TOF_INVALID else d / 10.0
                self.history.append(Sample(now, m, tof, -1, float("nan"), self._truth_mm()))  # type: ignore[arg-type]
