"""``stembot nano ...``: talk to a Nano, emulate one, build and flash the firmware.

The lead wires ``add_arguments`` into ``cli/main.py``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

EXAMPLES = """examples:
  stembot nano ping --port /dev/ttyUSB0            # firmware version, boot id, ToF rate, PID state
  stembot nano ping --port /tmp/nano --seconds 3
  stembot nano emulate --link /tmp/nano            # a simulated Nano on a pty (Ctrl-C to stop)
  stembot nano emulate --link /tmp/nano --firmware native --plant bench_20mm
  stembot nano build                               # host build + unit tests (make -C firmware test)
  stembot nano flash --port /dev/ttyUSB0           # avr-g++ image, uploaded with avrdude
"""


def add_arguments(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("nano", help="talk to, emulate, build or flash the Arduino Nano firmware",
                              description=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="nano_cmd", required=True)

    ping = sub.add_parser("ping", help="hello, then a few seconds of telemetry", description=EXAMPLES,
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    ping.add_argument("--port", required=True, help="pyserial URL: /dev/ttyUSB0, a pty path, socket://host:port")
    ping.add_argument("--baud", type=int, default=115200)
    ping.add_argument("--seconds", type=float, default=2.0)
    ping.set_defaults(func=cmd_ping)

    emu = sub.add_parser("emulate", help="run a simulated Nano on a pty", description=EXAMPLES,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    emu.add_argument("--link", default="/tmp/stembot-nano", help="stable symlink to the pty (default %(default)s)")
    emu.add_argument("--firmware", choices=("python", "native"), default="python")
    emu.add_argument("--plant", default="bench_16mm")
    emu.add_argument("--seed", type=int, default=0)
    emu.set_defaults(func=cmd_emulate)

    build = sub.add_parser("build", help="host build and unit tests of the firmware")
    build.set_defaults(func=lambda a: subprocess.call(["make", "-C", str(REPO / "firmware"), "all", "test"]))

    flash = sub.add_parser("flash", help="build the ATmega328P image and upload it with avrdude")
    flash.add_argument("--port", default="/dev/ttyUSB0")
    flash.add_argument("--baud", type=int, default=115200, help="bootloader baud: 115200 (new) or 57600 (old Nano)")
    flash.set_defaults(func=lambda a: subprocess.call(["make", "-C", str(REPO / "firmware"), "flash",
                                                       f"PORT={a.port}", f"BAUD={a.baud}"]))


def cmd_ping(args: argparse.Namespace) -> int:
    from services.bridge import protocol as P
    from services.bridge.link import SerialLink

    got: dict[str, list] = {}
    lock = threading.Lock()

    def on_packet(pkt: P.Packet) -> None:
        with lock:
            got.setdefault(type(pkt.msg).__name__, []).append(pkt.msg)

    link = SerialLink(args.port, args.baud, on_packet=on_packet).start()
    try:
        end = time.monotonic() + 3.0
        while not link.connected and time.monotonic() < end:
            time.sleep(0.02)
        if not link.connected:
            print(f"cannot open {args.port}: {link.stats.last_error}", file=sys.stderr)
            return 1
        link.send(P.Hello(P.PROTOCOL_VERSION, 0x50494E47))
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            link.send(P.Heartbeat(0))
            time.sleep(0.05)
        with lock:
            hello = (got.get("HelloReply") or [None])[-1]
            tofs = got.get("Tof", [])
            state = (got.get("State") or [None])[-1]
            faults = got.get("Fault", [])
        if hello is None:
            print(f"{args.port}: no HelloReply (is the STEMbot firmware on it?) parser: {link.parser.stats}")
            return 1
        print(f"firmware {hello.fw_major}.{hello.fw_minor}  protocol {hello.protocol}  boot {hello.boot_id:08x}"
              f"  e-stop {'latched' if hello.flags & 1 else 'off'}")
        valid = [t.distance_mm for t in tofs if t.distance_mm is not None]
        rate = len(tofs) / args.seconds
        print(f"ToF {rate:.1f} Hz, {len(valid)}/{len(tofs)} valid" +
              (f", mean {sum(valid) / len(valid):.1f} mm" if valid else ""))
        if state is not None:
            print(f"mode {P.Mode(state.mode).name}  motors {state.motors}  PID out {state.pid_out}"
                  f"  error {state.pid_error_mm:.2f} mm  setpoint {state.setpoint_mm:.1f} mm")
        for f in faults:
            print(f"fault {P.FaultCode(f.code).name if f.code in P.FaultCode._value2member_map_ else f.code}"
                  f" at {f.t_ms} ms (detail {f.detail})")
        print(f"parser {link.parser.stats}")
        return 0
    finally:
        link.close()


def cmd_emulate(args: argparse.Namespace) -> int:
    from sim.firmware_emulator import FirmwareEmulator, NativeFirmware, ensure_native_built, make_default_robot

    robot = make_default_robot(args.plant, args.seed)
    if args.firmware == "native":
        ensure_native_built()
        emu = NativeFirmware(robot=robot, link=args.link)
    else:
        emu = FirmwareEmulator(robot=robot, link=args.link)
    import signal

    def on_term(signum, frame):  # SIGTERM ends it like Ctrl-C, so the pty link is removed
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    with emu:
        print(f"simulated Nano ({args.firmware} firmware, {type(robot).__name__} on {args.plant}) at {emu.port}",
              flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0
