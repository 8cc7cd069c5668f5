"""The Python firmware core on a simulated 1 ms clock, with a host that says Hello and keeps the
link alive: the closed-loop runs of the ToF gate's tests and of ``firmware/tools/climb_heldout.py``
(and the schedule ``firmware/host/trace_tool`` replays for the C++ core), without a serial port."""

from __future__ import annotations

from common.motor_mix import unmix
from services.bridge import protocol as P
from sim.firmware_emulator import FirmwareCore, FirmwareParams


class ClockHal:
    """The core's HAL on a simulated 1 ms clock; ``tof`` is what the sensor reads next."""

    def __init__(self) -> None:
        self.t_us = 0
        self.tof = P.TOF_INVALID
        self.m = (0, 0, 0, 0)
        self.out = bytearray()

    def millis(self) -> int:
        return self.t_us // 1000

    def micros(self) -> int:
        return self.t_us

    def tof_read_01mm(self) -> int:
        return self.tof

    def motors(self, m) -> None:
        self.m = m

    def stalled(self) -> bool:
        return False

    def serial_write(self, data: bytes) -> None:
        self.out += data


class Run:
    """A Python core with a host that says Hello at 0 ms and sends a Heartbeat every 50 ms (the
    schedule of ``trace_tool``); ``step`` advances 1 ms with one ToF value."""

    def __init__(self, params: FirmwareParams = FirmwareParams()):
        self.hal = ClockHal()
        self.core = FirmwareCore(self.hal, params, boot_id=1)
        self.core.begin()
        self.hal.out.clear()
        self.parser = P.FrameParser()
        self.ms = 0
        self.faults: list[tuple[int, int, int]] = []  # (ms, code, detail)
        self.held_states = 0

    def step(self, tof_01mm: int) -> None:
        if self.ms == 0:
            self.core.feed(P.encode(P.Hello(P.PROTOCOL_VERSION, 1), 0))
        elif self.ms % 50 == 0:
            self.core.feed(P.encode(P.Heartbeat(0), 0))
        self.hal.tof = tof_01mm
        self.hal.t_us += 1000
        self.core.poll()
        for pkt in self.parser.feed(bytes(self.hal.out)):
            if isinstance(pkt.msg, P.Fault):
                self.faults.append((self.ms, pkt.msg.code, pkt.msg.detail))
            elif isinstance(pkt.msg, P.State) and pkt.msg.flags & P.StateFlags.TOF_HELD:
                self.held_states += 1
        self.hal.out.clear()
        self.ms += 1

    @property
    def pitch(self) -> float:
        return unmix(*self.hal.m)[2]
