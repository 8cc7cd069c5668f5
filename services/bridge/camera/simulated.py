"""Frames rendered by the simulator's D405 (``sim.camera``) at the simulated robot's camera pose.

The pose is read under the world's lock (the Nano emulator steps the robot in its own thread),
then the scene is ray cast outside it. Frames carry the robot's ``T_body_camera`` and the
ground-truth ``T_world_camera`` for ``sim/truth``.
"""

from __future__ import annotations

import threading
import time
from contextlib import nullcontext
from typing import Any, Optional

from common import d405
from common.messages import Intrinsics
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource


class SimCamera(CameraSource):
    name = "sim"
    live = False  # renders on demand; the node paces it

    def __init__(self, robot: Any, scene: Any, width: int = d405.DEFAULT_MODE[0], height: int = d405.DEFAULT_MODE[1],
                 noise: bool = True, seed: int = 0, lock: Optional[threading.RLock] = None):
        super().__init__()
        self.robot, self.scene = robot, scene
        self.width, self.height, self.noise, self.seed = width, height, noise, seed
        self.lock = lock
        self.camera: Any = None
        self.intrinsics: Optional[Intrinsics] = None

    def _do_open(self) -> None:
        try:
            from sim.camera import D405Camera
        except ImportError as exc:
            raise CameraError(f"camera.source=sim needs the simulator package: {exc}") from None
        self.camera = D405Camera(self.width, self.height, noise=self.noise, seed=self.seed)
        k = self.camera.intrinsics
        self.intrinsics = Intrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height)
        # The first render compiles (or loads) the numba kernels, which holds the GIL for up to
        # seconds: do it here, before the node starts the Nano link, not mid-mission.
        # A throwaway camera, so that the frames' noise sequence stays that of ``seed``.
        with self.lock if self.lock is not None else nullcontext():
            T = self.robot.camera_pose().copy()
        D405Camera(self.width, self.height, noise=self.noise, seed=self.seed).render(self.scene, T)

    def _do_read(self, timeout: float) -> Optional[CameraFrame]:
        with self.lock if self.lock is not None else nullcontext():
            T = self.robot.camera_pose().copy()
            T_body_camera = self.robot.config.T_body_camera.copy()
        stamp = time.time_ns()
        r = self.camera.render(self.scene, T)
        assert self.intrinsics is not None
        return CameraFrame(stamp, self.intrinsics, self.camera.depth_scale, r.depth, r.rgb, T_body_camera, T)
