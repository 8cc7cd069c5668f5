"""Bridge benchmark: serial round trips over a pty and camera frame rates, side by side.

Rows (``--json`` prints them as a JSON list of flat objects):

- ``ack_latency``: ActionCmd written by the host to its Ack parsed by the host, over a pty, for
  the Python firmware emulator and the host build of the C++ firmware.
- ``estop_stop``: e-stop written to the moment the emulated motors read zero.
- ``watchdog_stop``: last host byte written to the motors reading zero, after the host goes
  silent mid-action (the firmware watchdog is 250 ms).
- ``pid_hold``: noise-free ToF distance minus the setpoint over a hold, after 3 s to settle.
- ``camera_fps``: frames encoded and published (in-process bus) per second for each camera
  source, raw and with the message layer's JPEG/PNG encodings; ``realsense`` is listed as
  unavailable when no pyrealsense2 / no device.

    python -m bench.bridge            # table
    python -m bench.bridge --json     # JSON rows
    python -m bench.bridge --quick    # fewer repetitions (CI smoke)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cli.format import table


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def _row(metric: str, backend: str, xs: list[float], unit: str, **extra) -> dict:
    return {"metric": metric, "backend": backend, "n": len(xs), "unit": unit,
            "p50": round(_pct(xs, 0.5), 3), "p95": round(_pct(xs, 0.95), 3), "max": round(max(xs), 3),
            "mean": round(statistics.mean(xs), 3), **extra}


def _emulator(backend: str, **kw):
    from sim.firmware_emulator import FirmwareEmulator, NativeFirmware, ensure_native_built, make_default_robot

    robot = make_default_robot()
    if backend == "native":
        ensure_native_built()
        return NativeFirmware(robot=robot, **kw)
    return FirmwareEmulator(robot=robot, **kw)


class _Host:
    """A bare host on the link: records when each Ack arrives."""

    def __init__(self, port: str):
        from services.bridge import protocol as P
        from services.bridge.link import SerialLink

        self.P = P
        self.acks: dict[tuple[int, int], float] = {}
        self.events: dict[int, int] = {}
        self.cv = threading.Condition()
        self.link = SerialLink(port, on_packet=self._on_packet).start()
        end = time.monotonic() + 5
        while not self.link.connected and time.monotonic() < end:
            time.sleep(0.01)
        self.link.send(P.Hello(P.PROTOCOL_VERSION, 12345))
        time.sleep(0.05)

    def _on_packet(self, pkt) -> None:
        P = self.P
        with self.cv:
            if isinstance(pkt.msg, P.Ack):
                self.acks[(pkt.msg.ref_type, pkt.msg.ref_seq)] = time.perf_counter()
            elif isinstance(pkt.msg, P.ActionEvent):
                self.events[pkt.msg.id] = pkt.msg.state
            self.cv.notify_all()

    def command(self, msg, timeout: float = 1.0) -> float:
        with self.cv:
            self.acks.clear()  # seq numbers wrap at 256: never match an old ack
        t0 = time.perf_counter()
        seq = self.link.send(msg)
        with self.cv:
            self.cv.wait_for(lambda: (msg.TYPE, seq) in self.acks, timeout)
            t1 = self.acks.pop((msg.TYPE, seq), None)
        return float("nan") if t1 is None else (t1 - t0) * 1000.0

    def wait_event(self, id_: int, state: int, timeout: float = 2.0) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: self.events.get(id_) == state, timeout)

    def close(self) -> None:
        self.link.close()


def bench_serial(backend: str, reps: int) -> list[dict]:
    emu = _emulator(backend, record_truth=True)
    rows = []
    with emu:
        host = _Host(emu.port)
        P = host.P
        try:
            lat = []
            for i in range(reps):
                host.link.send(P.Heartbeat(0))
                lat.append(host.command(P.ActionCmd(1000 + i, P.Primitive.UP, 300, 5)))
                host.wait_event(1000 + i, P.ActionState.DONE)
            lat = [x for x in lat if x == x]
            rows.append(_row("ack_latency", backend, lat, "ms"))
            stops = []
            for i in range(max(3, reps // 20)):
                host.link.send(P.EStop(0))
                host.command(P.ActionCmd(5000 + i, P.Primitive.UP, 600, 2000))
                emu.wait_for(lambda: any(emu.motors), 1.0)
                t0 = time.monotonic()
                host.link.send(P.EStop(1))
                emu.wait_for(lambda: not any(emu.motors), 1.0)
                stops.append((next(t for t in emu.motor_stops if t >= t0) - t0) * 1000.0)
                host.link.send(P.EStop(0))
            rows.append(_row("estop_stop", backend, stops, "ms"))
        finally:
            host.close()
        wd = []
        for i in range(max(3, reps // 40)):
            host = _Host(emu.port)
            host.command(P.EStop(0))
            host.command(P.ActionCmd(7000 + i, P.Primitive.DOWN, 600, 2000))
            emu.wait_for(lambda: any(emu.motors), 1.0)
            t_last = time.monotonic()
            host.link.send(P.Heartbeat(0))
            host.close()  # the host goes silent mid-action
            emu.wait_for(lambda: not any(emu.motors), 2.0)
            wd.append((next(t for t in emu.motor_stops if t >= t_last) - t_last) * 1000.0)
            time.sleep(0.1)
        rows.append(_row("watchdog_stop", backend, wd, "ms", limit_ms=250))
    return rows


def bench_pid(backend: str, hold_s: float) -> list[dict]:
    from services.bridge.config import BridgeConfig, SerialConfig
    from services.bridge.core import BridgeCore

    emu = _emulator(backend, record_truth=True)
    with emu:
        with BridgeCore(BridgeConfig(serial=SerialConfig(port=emu.port))) as core:
            core.wait_ready(5)
            t0 = time.monotonic()
            time.sleep(3.0 + hold_s)
            sp = core.cfg.pid.setpoint_m * 1000
            err = [s.truth_mm - sp for s in list(emu.history) if s.t > t0 + 3.0 and s.truth_mm is not None]
            reading = [s.tof_mm - sp for s in list(emu.history) if s.t > t0 + 3.0 and s.tof_mm is not None]
    abs_err = [abs(e) for e in err]
    r = _row("pid_hold", backend, abs_err, "mm |error|", bias_mm=round(statistics.mean(err), 3),
             sd_mm=round(statistics.pstdev(err), 3), reading_sd_mm=round(statistics.pstdev(reading), 3))
    return [r]


def _synthetic_frames(n: int, w: int = 0, h: int = 0):
    """Frames of a D405 mode (its intrinsics and depth unit; default the stack's) with a smooth depth wave."""
    from common import d405

    w, h = (w, h) if w and h else d405.DEFAULT_MODE
    from common.messages import Frame

    rng = np.random.default_rng(0)
    K = d405.intrinsics(w, h)
    yy, xx = np.mgrid[0:h, 0:w]
    for i in range(n):
        depth = (1500 + 500 * np.sin(xx / 40.0 + i * 0.1) + rng.integers(0, 20, (h, w))).astype(np.uint16)
        rgb = np.stack([(xx + i) % 256, yy % 256, (xx * yy) % 256], -1).astype(np.uint8)
        yield Frame(seq=i, stamp_ns=i * 33_000_000, intrinsics=K, depth_scale=d405.DEPTH_SCALE, depth=depth, rgb=rgb)


def _make_tum(root: Path, n: int) -> None:
    import cv2

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir(parents=True)
    rl, dl = [], []
    for f in _synthetic_frames(n):
        t = 1.0 + f.seq / 30
        cv2.imwrite(str(root / f"depth/{t:.6f}.png"), (f.depth // 2).astype(np.uint16))
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), f.rgb[:, :, ::-1])
        rl.append(f"{t:.6f} rgb/{t:.6f}.png")
        dl.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rl) + "\n")
    (root / "depth.txt").write_text("\n".join(dl) + "\n")


def bench_cameras(frames: int) -> list[dict]:
    from common.bus import MemoryBus
    from common.recording import McapRecorder
    from services.bridge.camera import CameraError
    from services.bridge.camera.mcap_source import McapFrames
    from services.bridge.camera.realsense import RealSenseCamera
    from services.bridge.camera.simulated import SimCamera
    from services.bridge.camera.tum import TumFolder
    from services.bridge.camera_pump import FramePump

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-bridge-"))
    _make_tum(tmp / "tum", 30)
    with McapRecorder(tmp / "rec.mcap") as rec:
        for f in _synthetic_frames(30):
            rec.add("stembot/bench/camera/rgbd", f.encode(), log_time_ns=f.stamp_ns + 1)

    def sim_source():
        from sim.firmware_emulator import make_default_robot
        from sim.scene import make_scene

        robot = make_default_robot()
        return SimCamera(robot, make_scene(robot.plant))

    sources = {"sim": sim_source, "tum": lambda: TumFolder(tmp / "tum"), "mcap": lambda: McapFrames(tmp / "rec.mcap")}
    for name, make in sources.items():
        for rgb_codec, depth_codec in (("raw", "raw"), ("jpeg", "png")):
            src = make()
            bus = MemoryBus()
            nbytes = [0]

            def publish(msg, bus=bus, nbytes=nbytes):
                data = msg.encode()
                nbytes[0] += len(data)
                bus.put("stembot/bench/camera/rgbd", data)
            bus.sent = _NullList()
            pump = FramePump(src, rate_hz=10_000.0, on_frame=publish, rgb_codec=rgb_codec, depth_codec=depth_codec)
            src.open()
            pump.run(threading.Event(), max_frames=2)  # warm up (first render, file cache)
            t0 = time.perf_counter()
            pump.run(threading.Event(), max_frames=2 + frames)
            dt = time.perf_counter() - t0
            src.close()
            rows.append({"metric": "camera_fps", "backend": name, "codecs": f"{rgb_codec}/{depth_codec}",
                         "n": frames, "fps": round(frames / dt, 1), "kB_per_frame": round(nbytes[0] / (2 + frames) / 1024, 1)})
    try:
        cam = RealSenseCamera()
        cam.open()
        cam.close()
        rows.append({"metric": "camera_fps", "backend": "realsense", "codecs": "-", "n": 0, "fps": None,
                     "note": "device present: measure with the live service (stembot status)"})
    except CameraError as exc:
        rows.append({"metric": "camera_fps", "backend": "realsense", "codecs": "-", "n": 0, "fps": None,
                     "note": f"unavailable: {str(exc)[:60]}"})
    return rows


class _NullList(list):
    """MemoryBus.sent keeps every payload; a benchmark must not."""

    def append(self, item) -> None:  # noqa: D401
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bridge", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the rows as a JSON list")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--backends", default="python,native", help="firmware backends (python,native)")
    ap.add_argument("--skip", default="", help="comma list of parts to skip: serial,pid,camera")
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.ERROR)
    reps = 40 if args.quick else 200
    skip = set(filter(None, args.skip.split(",")))
    rows: list[dict] = []
    for backend in filter(None, args.backends.split(",")):
        if "serial" not in skip:
            rows += bench_serial(backend, reps)
        if "pid" not in skip:
            rows += bench_pid(backend, 2.0 if args.quick else 8.0)
    if "camera" not in skip:
        rows += bench_cameras(10 if args.quick else 40)
    if args.json:
        print(json.dumps(rows))
    else:
        cols = ["metric", "backend", "codecs", "n", "unit", "p50", "p95", "max", "mean", "fps", "kB_per_frame",
                "bias_mm", "sd_mm", "note"]
        print(table(rows, [c for c in cols if any(c in r for r in rows)], missing="-"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
