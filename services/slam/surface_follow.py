"""Dead reckoning along the mapped stem surface: the body rides the chord between its wheel pairs.

Why: where the view is blind (the stem nearer than the depth floor, which is what a bend towards
the camera and the 90-degree junction's inner corner both do), the commanded slide was carried
as a straight line along the learnt slide axis. But the robot does not slide straight there: its
drive wheels (the body origin) and its upper wheels (``wheel_base_m`` up the body) both stay on
the stem's surface, so the body turns with the chord between them: ~70 degrees over a 50 mm bend,
90 degrees round a junction's inner corner. That surface was mapped before it came too near to
see. ``SurfacePath`` extracts the contact line from the map (the points in the body's x-z plane
through the drive-wheel contact, marched from the contact along the slide direction, each step
snapped onto the line fitted to the nearby surface points); ``SurfacePath.camera_pose`` places the
body on it for a given slide with both wheel pairs on the line and the camera held in the body
frame it had at the last registered frame. No ground truth: the map and the motor commands only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import ConfigSection
from common.robot_geometry import WHEEL_BASE_M
from common.se3 import inv


@dataclass(frozen=True)
class SurfaceFollowConfig(ConfigSection):
    """How the contact line is read from the map (``OdometryConfig.surface``)."""

    enabled: bool = True
    """Follow the mapped surface in blind stretches; False: a straight slide along the learnt axis."""
    wheel_base_m: float = WHEEL_BASE_M
    """Drive wheels (the body origin) to upper wheels along the body: the chord the body rides."""
    step_m: float = 0.002
    """Marching step along the contact line (about the map's voxel)."""
    slab_m: float = 0.003
    """Half-width of the slab about the body's x-z plane whose map points make the contact line."""
    radius_m: float = 0.005
    """Map points within this distance of a step's candidate fix the line's direction there."""
    min_points: int = 4
    """Fewer points near a step: the surface is not mapped there, the line goes on straight."""
    max_turn_rad: float = 1.75
    """Largest turn of the line in one step: an inner corner turns it by up to its junction's
    angle (90 degrees and a little) at once; more is a stray point (a leaf), not the surface."""
    corner_cos: float = 0.3
    """A fitted direction this close to square to the line's is the other face of an inner
    corner: it is taken towards the body's side (a concave corner turns the wheels that way)."""
    length_m: float = 0.25
    """How far ahead the line is extracted (the blind stretch plus the wheel base)."""


class SurfacePath:
    """The contact line ahead of the drive wheels, in the plane of the body's x (normal) and the
    slide direction, as a 2-D polyline (``a`` along the slide, ``b`` along the normal)."""

    def __init__(self, config: SurfaceFollowConfig, T_world_camera: np.ndarray, T_body_camera: np.ndarray,
                 slide_dir_camera: np.ndarray, map_points: np.ndarray) -> None:
        self.config = c = config
        T_wb = np.asarray(T_world_camera, float) @ inv(np.asarray(T_body_camera, float))
        t = T_wb[:3, :3] @ T_body_camera[:3, :3] @ np.asarray(slide_dir_camera, float)  # world
        t = t / np.linalg.norm(t)
        y = np.cross(t, T_wb[:3, 0])  # the plane of the slide and the body's normal
        y /= np.linalg.norm(y)
        n = np.cross(y, t)  # the surface normal: the body's x less its lean
        self.origin, self.t, self.n, self.y = T_wb[:3, 3].copy(), t, n, y
        q = np.asarray(map_points, float).reshape(-1, 3) - self.origin
        keep = np.abs(q @ y) <= c.slab_m
        P = np.stack([q[keep] @ t, q[keep] @ n], axis=1)
        P = P[(P[:, 0] > -c.radius_m) & (P[:, 0] < c.length_m + c.radius_m)
              & (np.abs(P[:, 1]) < c.length_m)]
        self.path, self.supported = self._march(P)
        self._arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))])
        B0 = self._body(0.0)
        self._camera_in_body = inv(B0) @ np.asarray(T_world_camera, float) if B0 is not None else None

    def _march(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        q, d = np.zeros(2), np.array([1.0, 0.0])
        pts, ok = [q.copy()], [True]
        for _ in range(int(np.ceil(c.length_m / c.step_m))):
            cand = q + c.step_m * d
            near = P[np.sum((P - cand) ** 2, axis=1) <= c.radius_m ** 2] if len(P) else P
            new, supported = cand, bool(cand[0] <= c.wheel_base_m)  # the body's own chord stands there
            if len(near) >= c.min_points:
                m = near.mean(axis=0)
                _, _, vt = np.linalg.svd(near - m, full_matrices=False)
                e = vt[0]
                side = np.array([-d[1], d[0]])  # towards the body: where an inner corner's other face goes
                if abs(e @ d) >= self.config.corner_cos:
                    e = e if e @ d >= 0 else -e
                else:
                    e = e if e @ side >= 0 else -e
                snapped = m + ((cand - m) @ e) * e
                step = snapped - q
                if np.linalg.norm(step) > 1e-9:
                    nd = step / np.linalg.norm(step)
                    if np.arccos(np.clip(nd @ d, -1.0, 1.0)) <= c.max_turn_rad:
                        new, supported = q + c.step_m * nd, True
            d = (new - q) / np.linalg.norm(new - q)
            q = new
            pts.append(q.copy())
            ok.append(supported)
        return np.array(pts), np.array(ok)

    def _point(self, s: float) -> np.ndarray:
        s = float(np.clip(s, 0.0, self._arc[-1]))
        return np.array([np.interp(s, self._arc, self.path[:, 0]), np.interp(s, self._arc, self.path[:, 1])])

    def _body(self, s: float) -> np.ndarray | None:
        """Body frame (world) with the drive wheels ``s`` along the line and the upper wheels on it
        ``wheel_base_m`` away; None past the extracted line's end."""
        w = self.config.wheel_base_m
        if s < 0 or s > self._arc[-1]:
            return None
        p = self._point(s)
        dist = np.linalg.norm(self.path - p, axis=1)
        ahead = np.nonzero((self._arc > s) & (dist >= w))[0]
        if len(ahead) == 0:
            return None
        k = int(ahead[0])
        # the crossing of the circle of radius w about p on the segment k-1 -> k
        a, b = self.path[k - 1], self.path[k]
        da, db = np.linalg.norm(a - p), np.linalg.norm(b - p)
        f = 0.0 if db <= da else float(np.clip((w - da) / (db - da), 0.0, 1.0))
        u = a + f * (b - a)
        h = (u - p) / max(np.linalg.norm(u - p), 1e-12)
        z = h[0] * self.t + h[1] * self.n
        x = -h[1] * self.t + h[0] * self.n
        B = np.eye(4)
        B[:3, 0], B[:3, 1], B[:3, 2] = x, self.y, z
        B[:3, 3] = self.origin + p[0] * self.t + p[1] * self.n
        return B

    def supported_to(self) -> float:
        """Arc length up to which every step of the line was fixed by map points."""
        bad = np.nonzero(~self.supported)[0]
        return float(self._arc[-1] if len(bad) == 0 else self._arc[max(int(bad[0]) - 1, 0)])

    def camera_pose(self, slide_m: float, pitch_rad: float = 0.0) -> np.ndarray | None:
        """The camera's world pose after the drive wheels slid ``slide_m`` along the line and the
        body pitched by ``pitch_rad`` about them (positive: the top away from the stem; the camera
        otherwise held in the body as at the start), or None where the line does not reach or the
        upper wheels would stand on a stretch no map point supports."""
        if self._camera_in_body is None or slide_m + self.config.wheel_base_m > self.supported_to() + 1e-9:
            return None
        B = self._body(slide_m)
        if B is None:
            return None
        c, s = np.cos(pitch_rad), np.sin(pitch_rad)
        P = np.eye(4)
        P[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        return B @ P @ self._camera_in_body
