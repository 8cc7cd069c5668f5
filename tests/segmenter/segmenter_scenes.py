"""Analytic RGB-D test scenes: exact ray casts of cylinders (stems) and rectangles (leaf blades).

These are test inputs with known geometry, for checking features against closed-form values;
the realistic scenes come from ``sim``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.messages import Intrinsics

D405_424 = Intrinsics(fx=215.0, fy=215.0, cx=212.0, cy=120.0, width=424, height=240)
BARK = (125, 108, 92)   # grey-brown bark (HSV saturation 0.26, like the simulator's barks)
LEAF = (60, 130, 45)
WALL = (200, 200, 195)


@dataclass
class Cylinder:
    centre: tuple[float, float, float]  # a point on the axis, camera frame [m]
    axis: tuple[float, float, float]
    radius: float
    colour: tuple[int, int, int] = BARK
    label: int = 1


@dataclass
class Rect:
    centre: tuple[float, float, float]
    u: tuple[float, float, float]       # in-plane half-axis vectors [m]
    v: tuple[float, float, float]
    colour: tuple[int, int, int] = LEAF
    label: int = 2


@dataclass
class Scene:
    shapes: list = field(default_factory=list)
    intrinsics: Intrinsics = field(default_factory=lambda: D405_424)

    def rays(self) -> np.ndarray:
        k = self.intrinsics
        v, u = np.mgrid[0:k.height, 0:k.width]
        d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], -1)
        return d  # z component 1, so t is depth

    def render(self, noise_m: float = 0.0, seed: int = 0):
        """(rgb uint8, depth_m float32 with 0 = no return, labels uint8 with 0 = none)."""
        d = self.rays()
        k = self.intrinsics
        depth = np.full((k.height, k.width), np.inf)
        rgb = np.zeros((k.height, k.width, 3), np.uint8)
        labels = np.zeros((k.height, k.width), np.uint8)
        for s in self.shapes:
            t = _hit(s, d)
            closer = t < depth
            depth[closer] = t[closer]
            rgb[closer] = s.colour
            labels[closer] = s.label
        depth[~np.isfinite(depth)] = 0.0
        if noise_m:
            rng = np.random.default_rng(seed)
            depth = np.where(depth > 0, depth + rng.normal(0, noise_m, depth.shape), 0.0)
        return rgb, depth.astype(np.float32), labels


def _hit(s, d: np.ndarray) -> np.ndarray:
    if isinstance(s, Cylinder):
        a = np.asarray(s.axis, float) / np.linalg.norm(s.axis)
        c = np.asarray(s.centre, float)
        w = d - (d @ a)[..., None] * a
        q = -c + (c @ a) * a
        A = np.einsum("...i,...i", w, w)
        B = 2 * (w @ q)
        C = q @ q - s.radius**2
        disc = B * B - 4 * A * C
        t = (-B - np.sqrt(np.clip(disc, 0, None))) / (2 * A)
        return np.where((disc >= 0) & (t > 0), t, np.inf)
    u, v = np.asarray(s.u, float), np.asarray(s.v, float)
    n = np.cross(u, v)
    c = np.asarray(s.centre, float)
    t = (c @ n) / (d @ n)
    p = d * t[..., None] - c
    inside = (np.abs(p @ u) <= u @ u) & (np.abs(p @ v) <= v @ v) & (t > 0)
    return np.where(inside, t, np.inf)
