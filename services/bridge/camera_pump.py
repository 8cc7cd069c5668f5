"""The frame pump: reads a camera source and hands ``Frame`` messages on at a fixed rate.

Kept apart from the node so a test or a benchmark can run it without a bus. Live sources are
decimated to ``rate_hz`` (the newest frame after each period is sent, older ones dropped);
replay and simulated sources are read once per period. A camera error is logged, the source is
reopened after ``retry_s`` (a missing optional package ends the pump: retrying cannot fix it);
the end of a replay without ``loop`` ends the pump.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Optional

from common.counters import Counters
from common.messages import Frame, Pose
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource, CameraUnavailable

log = logging.getLogger("bridge.camera_pump")


def frame_message(cf: CameraFrame, seq: int, source: str, rgb_codec: str = "raw", depth_codec: str = "raw") -> Frame:
    return Frame(seq=seq, stamp_ns=cf.stamp_ns, intrinsics=cf.intrinsics, depth_scale=float(cf.depth_scale),
                 depth=cf.depth, rgb=cf.rgb, T_body_camera=cf.T_body_camera,
                 rgb_codec=rgb_codec if cf.rgb is not None else "raw", depth_codec=depth_codec, source=source)


class PumpStats(Counters):
    """Frames read from the camera, sent, decimated away, and read errors."""

    NAMES = ("read", "sent", "dropped", "errors")


class FramePump:
    def __init__(self, source: CameraSource, rate_hz: float, on_frame: Callable[[Frame], None], *,
                 on_truth: Optional[Callable[[Pose], None]] = None, rgb_codec: str = "raw",
                 depth_codec: str = "raw", retry_s: float = 1.0):
        self.source, self.period = source, 1.0 / rate_hz
        self.on_frame, self.on_truth = on_frame, on_truth
        self.rgb_codec, self.depth_codec, self.retry_s = rgb_codec, depth_codec, retry_s
        self.stats = PumpStats()
        self.seq = 0

    def run(self, stop: threading.Event, max_frames: Optional[int] = None) -> None:
        next_t = time.monotonic()
        while not stop.is_set() and (max_frames is None or self.stats.sent < max_frames):
            try:
                self.source.open()
                cf = self.source.read(timeout=1.0)
            except CameraUnavailable as exc:  # a missing package does not come back by retrying
                self.stats.error("errors", exc)
                log.error("camera %s unavailable: %s; no camera/rgbd from this bridge", self.source.name, exc)
                return
            except CameraError as exc:
                self.stats.error("errors", exc)
                log.warning("camera %s: %s (retrying in %.1f s)", self.source.name, exc, self.retry_s)
                self.source.close()
                stop.wait(self.retry_s)
                continue
            if cf is None:
                if not self.source.live:
                    log.info("camera %s: end of replay", self.source.name)
                    return
                continue
            self.stats.read += 1
            now = time.monotonic()
            if self.source.live and now < next_t:
                self.stats.dropped += 1  # decimate a 30 Hz camera to rate_hz
                continue
            self._send(cf)
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t, delay = time.monotonic(), 0.0
            if not self.source.live:
                stop.wait(delay)

    def _send(self, cf: CameraFrame) -> None:
        msg = frame_message(cf, self.seq, self.source.name, self.rgb_codec, self.depth_codec)
        self.on_frame(msg)
        if self.on_truth is not None and cf.truth_T_world_camera is not None:
            self.on_truth(Pose(seq=self.seq, stamp_ns=cf.stamp_ns, T_world_camera=cf.truth_T_world_camera))
        self.seq += 1
        self.stats.sent += 1
