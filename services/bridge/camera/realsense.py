"""Live Intel RealSense D405 through ``pyrealsense2`` (optional: ``pip install 'stembot[realsense]'``).

Depth is aligned to colour by librealsense (``rs.align``), so both images share the colour
stream's intrinsics, which are read from the device, as is the depth scale (the D405 reports
0.0001 m per unit, i.e. 10000 units per metre). The import is lazy: without the package the
source raises ``CameraUnavailable`` when opened, and nothing else in the bridge needs it.
"""

from __future__ import annotations

import time
from typing import Any, Optional

import numpy as np

from common import d405
from common.messages import Intrinsics
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource, CameraUnavailable, default_T_body_camera


def import_pyrealsense2() -> Any:
    try:
        import pyrealsense2 as rs  # type: ignore[import-not-found]
    except ImportError:
        raise CameraUnavailable("camera.source=realsense needs pyrealsense2: pip install 'stembot[realsense]' "
                                "(or pyrealsense2 built for this platform)") from None
    return rs


class RealSenseCamera(CameraSource):
    name = "realsense"
    live = True

    def __init__(self, width: int = d405.DEFAULT_MODE[0], height: int = d405.DEFAULT_MODE[1], fps: int = 30, serial: str = "",
                 T_body_camera: Optional[np.ndarray] = None):
        super().__init__()
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self.T_body_camera = default_T_body_camera() if T_body_camera is None else T_body_camera
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None
        self.intrinsics: Optional[Intrinsics] = None
        self.depth_scale = 0.0

    def _do_open(self) -> None:
        rs = self._rs = import_pyrealsense2()
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as exc:  # librealsense reports every device problem as RuntimeError
            raise CameraError(f"realsense: cannot start {self.width}x{self.height}@{self.fps}: {exc}") from None
        metres_per_unit = profile.get_device().first_depth_sensor().get_depth_scale()
        self.depth_scale = 1.0 / metres_per_unit
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = Intrinsics(fx=intr.fx, fy=intr.fy, cx=intr.ppx, cy=intr.ppy,
                                     width=intr.width, height=intr.height)
        self._align = rs.align(rs.stream.color)

    def _do_read(self, timeout: float) -> Optional[CameraFrame]:
        try:
            frames = self._pipe.wait_for_frames(int(timeout * 1000))
        except RuntimeError:
            return None  # no frame within the timeout
        host_ns = time.time_ns()
        aligned = self._align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            return None
        # Device timestamps in the global time domain are host-clock milliseconds; others are not.
        rs = self._rs
        if depth.get_frame_timestamp_domain() == rs.timestamp_domain.global_time:
            stamp_ns = int(depth.get_timestamp() * 1e6)
        else:
            stamp_ns = host_ns
        assert self.intrinsics is not None
        return CameraFrame(stamp_ns, self.intrinsics, self.depth_scale,
                           np.asanyarray(depth.get_data()).copy(), np.asanyarray(color.get_data()).copy(),
                           self.T_body_camera.copy())

    def _do_close(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None
