"""Camera sources behind one interface (``CameraSource``), and ``make_camera(config)``.

The registry is an explicit dict; a source's optional dependency is imported only when that
source is opened, so the bridge runs without pyrealsense2 unless ``source = "realsense"``.
"""

from __future__ import annotations

from typing import Any, Optional

from services.bridge.camera.base import (CameraError, CameraFrame, CameraSource, CameraUnavailable,
                                         default_T_body_camera)
from services.bridge.config import CameraSourceConfig

__all__ = ["CameraError", "CameraFrame", "CameraSource", "CameraUnavailable", "default_T_body_camera",
           "make_camera"]


def make_camera(cfg: CameraSourceConfig, world: Any = None) -> Optional[CameraSource]:
    """The source ``cfg.source`` names; ``world`` (a ``SimWorld``) is needed for ``sim``.
    Returns None for ``none``."""
    if cfg.source == "none":
        return None
    if cfg.source == "realsense":
        from services.bridge.camera.realsense import RealSenseCamera
        return RealSenseCamera(cfg.width, cfg.height, serial=cfg.realsense_serial)
    if cfg.source == "tum":
        from services.bridge.camera.tum import TumFolder
        return TumFolder(cfg.path, depth_scale=cfg.tum_depth_scale, loop=cfg.loop)
    if cfg.source == "mcap":
        from services.bridge.camera.mcap_source import McapFrames
        return McapFrames(cfg.path, loop=cfg.loop, topic=cfg.mcap_topic)
    if cfg.source == "sim":
        if world is None:
            raise CameraError("camera.source=sim needs the simulated world: run the bridge with mode=sim")
        from services.bridge.camera.simulated import SimCamera
        return SimCamera(world.robot, world.camera_scene, cfg.width, cfg.height, noise=world.cfg.camera_noise,
                         seed=world.cfg.seed, lock=world.lock)
    raise CameraError(f"unknown camera source {cfg.source!r}")
