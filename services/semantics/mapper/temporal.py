"""Each pixel's depth averaged with what the previous posed frames measured of the same surface.

Why: from 0.3-0.5 m the D405's depth noise ``sigma_z = z^2 sigma_d / (f B)`` spans 1-3 voxels,
and most of it is spatially correlated (patches of ~8 px move together), so averaging within
one image cannot remove it. The noise is independent from frame to frame, though, and the poses
say where each surface point of the last frame lies in this one. So each pixel of the current
frame is backprojected, moved into the previous camera, and the previous *fused* depth is read
there (bilinear, only between four valid pixels on one surface); that surface point, moved back,
is the prediction. Where measurement and prediction agree within ``gate_k`` standard deviations
of their difference, the pixel becomes their weighted mean (a Kalman update with equal noise per
measurement: ``z = (z_m + n z_p) / (n + 1)``, ``n`` the measurements the prediction carries,
at most ``max_frames`` so that a slow pose drift or a moving leaf is forgotten); elsewhere (an
occlusion, a disocclusion, a new surface) it starts again from the measurement. After ``n``
frames the noise is ``sigma_z / sqrt(n)``: a voxel-sized error needs ~4 views, not luck.

Multi-view consistency: a pixel that the prediction contradicts (beyond the gate; at an edge of
the last view, one that matches none of the four surfaces there) is left out of this frame's
map and only seeds the state. A mixed ("flying") depth between a leaf and what is behind it
changes from view to view, so it is contradicted every time; a real surface that appears (a
disocclusion) is confirmed by the next view, one frame late. The prediction carries
``n_b = 1 / (sum w_i / sqrt(n_i))^2`` measurements (bilinear weights ``w_i``): the variance of
an interpolation of four correlated fused pixels is at most that.

Pure numpy; the state is the last fused image, its counts and its pose. Frames must come in
sequence order (they do: the mapper fuses by seq); intrinsics or size changes reset the state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import ConfigSection


@dataclass(frozen=True)
class TemporalConfig(ConfigSection):
    """The frame-to-frame depth filter; ``max_frames`` <= 1 turns it off."""

    max_frames: int = 8
    """A fused pixel carries at most this many measurements (noise down to ``1/sqrt(8)``, ~0.35
    of one frame's): beyond it the gain is small and a pose error or a leaf moving in the wind
    would be averaged in for too long (8 frames: ~0.3 s at 30 Hz)."""
    gate_k: float = 3.0
    """Measurement and prediction belong to one surface while they differ by at most this many
    standard deviations of their difference (3: 0.3 % of true matches are refused)."""
    max_motion_m: float = 0.05
    """Camera motion beyond which the previous frame is not used (little overlap, pose error)."""
    drop_contradicted: bool = True
    """A pixel whose depth a prediction of the previous view contradicts (beyond the gate) is
    left out of this frame's map (kept in the filter's state): it is a flying pixel the mask let
    through (their depth changes from frame to frame), or a surface just uncovered, which the next
    view confirms. Multi-view consistency at the cost of one frame for what is new behind an edge."""
    weight_hits: bool = False
    """Weight each hit by the noise of its fused depth, ``sigma_z / sqrt(n)`` (``n`` the
    measurements it averages), not by one frame's: a pixel that ``n`` views agree on is that much
    more likely to lie in its voxel, and an unconfirmed one (a new surface, a flying pixel that
    the mask let through, whose depth changes from frame to frame) keeps one frame's small weight.
    Off: on the tuning scenes it added 6 % coverage but 0.09 mm to the mean (docs/mapper.md)."""

    def check(self) -> None:
        from common.errors import ConfigError

        if self.max_frames < 0 or not self.gate_k > 0 or not self.max_motion_m > 0:
            raise ConfigError("temporal filter needs max_frames >= 0, gate_k > 0, max_motion_m > 0")


class TemporalDepthFilter:
    """Fuses each depth image with the previous fused one (see the module docstring)."""

    def __init__(self, cfg: TemporalConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._z: np.ndarray | None = None  # previous fused depth [m], 0 invalid
        self._n: np.ndarray | None = None  # measurements per fused pixel
        self._T: np.ndarray | None = None
        self._K: tuple[float, float, float, float] | None = None
        self.views: np.ndarray | None = None  # measurements per pixel of the last result (0: invalid)
        self.fused_px = 0  # pixels averaged with a prediction (over all frames)
        self.contradicted_px = 0  # pixels a prediction contradicted (over all frames)

    def __call__(self, z: np.ndarray, intrinsics: tuple[float, float, float, float], T_world_camera: np.ndarray,
                 sigma_per_m2: float) -> np.ndarray:
        """The fused depth [m] of this frame (a new array); ``z`` 0 where invalid or removed."""
        z = np.asarray(z, np.float32)
        T = np.asarray(T_world_camera, np.float64)
        intr = tuple(float(x) for x in intrinsics)
        if self.cfg.max_frames <= 1 or not sigma_per_m2 > 0:
            self.views = (z > 0).astype(np.float32)
            return z.copy()
        prev_ok = (self._z is not None and self._z.shape == z.shape and self._K == intr
                   and np.linalg.norm(self._T[:3, 3] - T[:3, 3]) <= self.cfg.max_motion_m)
        out = z.copy()
        n_out = (z > 0).astype(np.float32)
        contra = self._fuse(z, out, n_out, intr, T, sigma_per_m2) if prev_ok else None
        self._z, self._n, self._T, self._K = out, n_out, T, intr
        result, views = out.copy(), n_out.copy()
        if contra is not None and self.cfg.drop_contradicted:
            result[contra] = 0
            views[contra] = 0
        self.views = views
        return result

    def _fuse(self, z: np.ndarray, out: np.ndarray, n_out: np.ndarray, intr: tuple[float, float, float, float],
              T: np.ndarray, sigma_per_m2: float) -> np.ndarray:
        """Fuses ``out``/``n_out`` in place; returns the pixels a prediction contradicted."""
        fx, fy, cx, cy = intr
        H, W = z.shape
        contra = np.zeros((H, W), bool)
        vv, uu = np.nonzero(z > 0)
        if len(vv) == 0:
            return contra
        zm = z[vv, uu].astype(np.float64)
        # the current pixel's surface point, in the previous camera
        X = np.stack([(uu - cx) / fx * zm, (vv - cy) / fy * zm, zm], 1)
        rel = np.linalg.inv(self._T) @ T  # current camera -> previous camera
        Xp = X @ rel[:3, :3].T + rel[:3, 3]
        front = Xp[:, 2] > 1e-3
        up = np.where(front, Xp[:, 0] / np.where(front, Xp[:, 2], 1) * fx + cx, -10)
        vp = np.where(front, Xp[:, 1] / np.where(front, Xp[:, 2], 1) * fy + cy, -10)
        u0 = np.floor(up).astype(np.int64)
        v0 = np.floor(vp).astype(np.int64)
        ok = (u0 >= 0) & (v0 >= 0) & (u0 < W - 1) & (v0 < H - 1)
        idx = np.nonzero(ok)[0]
        u0, v0, au, av = u0[idx], v0[idx], (up[idx] - u0[idx]), (vp[idx] - v0[idx])
        zp = self._z
        q = np.stack([zp[v0, u0], zp[v0, u0 + 1], zp[v0 + 1, u0], zp[v0 + 1, u0 + 1]], 1).astype(np.float64)
        nq = np.stack([self._n[v0, u0], self._n[v0, u0 + 1], self._n[v0 + 1, u0], self._n[v0 + 1, u0 + 1]], 1)
        # four valid pixels on one surface: their spread within the gate of a single measurement
        lo, hi = q.min(1), q.max(1)
        sig_q = sigma_per_m2 * hi * hi
        one = (lo > 0) & (hi - lo <= self.cfg.gate_k * sig_q * np.sqrt(2.0))
        wq = np.stack([(1 - au) * (1 - av), au * (1 - av), (1 - au) * av, au * av], 1)
        zb = (q * wq).sum(1)
        # the measurements the interpolated prediction carries: its variance is at most
        # (sum w_i sigma / sqrt(n_i))^2 however the four are correlated (they share views)
        nb = 1.0 / np.square((wq / np.sqrt(np.maximum(nq, 1.0))).sum(1))
        # the previous surface point under the pixel, moved back into the current camera: its
        # depth there is linear in the previous depth, z_pred = a z_prev + b
        inv = np.linalg.inv(rel)
        a = inv[2, 0] * (up[idx] - cx) / fx + inv[2, 1] * (vp[idx] - cy) / fy + inv[2, 2]
        b = inv[2, 3]
        zpred = a * zb + b
        zcur = zm[idx]
        sig = sigma_per_m2 * zcur * zcur
        gate = self.cfg.gate_k * sig * np.sqrt(1.0 + 1.0 / np.maximum(nb, 1.0))
        agree = one & (np.abs(zcur - zpred) <= gate)
        # at an edge of the last view (the four are not one surface) the pixel is consistent if it
        # is any of the surfaces there; it is contradicted if it is none of them (a mixed depth)
        valid_q = q > 0
        edge = ~one & valid_q.any(1)
        gate_q = self.cfg.gate_k * sig[:, None] * np.sqrt(1.0 + 1.0 / np.maximum(nq, 1.0))
        near_any = (valid_q & (np.abs(zcur[:, None] - (a[:, None] * q + b)) <= gate_q)).any(1)
        c = idx[(one & ~agree) | (edge & ~near_any)]
        contra[vv[c], uu[c]] = True
        self.contradicted_px += int(len(c))
        if not agree.any():
            return contra
        j = idx[agree]
        nb = np.minimum(nb[agree], self.cfg.max_frames - 1)
        fused = (zcur[agree] + nb * zpred[agree]) / (nb + 1.0)  # n_b measurements + this one
        out[vv[j], uu[j]] = fused.astype(np.float32)
        n_out[vv[j], uu[j]] = (nb + 1.0).astype(np.float32)
        self.fused_px += int(len(j))
        return contra
