"""Helpers of the PIN backend tests: simulator frames along a camera path, configs."""

from __future__ import annotations

import dataclasses

import numpy as np

from services.slam.backend import DepthFrame, Intrinsics
from services.slam.config import PreprocessConfig, SlamConfig
from services.slam.pin.config import PinConfig

FPS = 30.0


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera (OpenCV axes) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


def stem_path(n: int, step_m: float = 0.0015, radius_m: float = 0.12, z0: float = 0.25,
              yaw_amplitude: float = 0.3, down_after: int | None = None) -> list[np.ndarray]:
    """A camera climbing beside the stem (z up, ``step_m`` per frame), swinging around it by
    +-``yaw_amplitude`` rad, looking 6 cm up the stem; optionally back down after a while."""
    poses = []
    for i in range(n):
        k = i if down_after is None or i <= down_after else 2 * down_after - i
        a = yaw_amplitude * np.sin(2 * np.pi * k / max(n, 1))
        z = z0 + step_m * k
        poses.append(look_at([radius_m * np.cos(a), radius_m * np.sin(a), z], [0.0, 0.0, z + 0.06]))
    return poses


class SimSequence:
    """Rendered frames and their true poses (``(stamp_ns, T_world_camera)``)."""

    def __init__(self, plant: str, poses: list[np.ndarray], noise: bool = True, seed: int = 0) -> None:
        from sim.camera import D405Camera
        from sim.plants import make_plant
        from sim.scene import make_scene

        self.plant = make_plant(plant, seed)
        scene = make_scene(self.plant)
        cam = D405Camera(424, 240, noise=noise, seed=seed)
        k = cam.intrinsics
        self.intrinsics = Intrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        self.frames, self.truth, self.renders = [], [], []
        for i, T in enumerate(poses):
            r = cam.render(scene, T)
            stamp = int(round(i * 1e9 / FPS))
            self.frames.append(DepthFrame(i, stamp, self.intrinsics, cam.depth_scale, r.depth))
            self.truth.append((stamp, T))
            self.renders.append(r)


def d405_config(**pin_options) -> SlamConfig:
    return SlamConfig(backend="pin", preprocess=PreprocessConfig(pixel_stride=2),
                      pin=dataclasses.replace(PinConfig(), **pin_options))
