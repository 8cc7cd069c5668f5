"""Small rigid-body and curve-frame helpers (numpy only).

Rotation-minimising frames along a polyline let an angle around a stem keep its meaning as the
stem bends: the robot's ``angle`` is measured from the frame's normal ``N`` towards ``B = t x N``,
so a positive angle is counter-clockwise seen from the distal end.
"""

from __future__ import annotations

import numpy as np

# The rotations live in common.se3; they are named here too for the simulator's modules.
from common.se3 import any_perpendicular, axis_angle, cross3, rot_y, rotation_between, slerp_rotation, unit3

__all__ = ["any_perpendicular", "axis_angle", "cross3", "normalize", "polyline_frames", "rot_y",
           "rotation_between", "slerp_rotation", "unit3"]


def normalize(v: np.ndarray, axis: int = -1) -> np.ndarray:
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, 1e-12)


def polyline_frames(points: np.ndarray, n0: np.ndarray | None = None):
    """Arc length, tangents and rotation-minimising normals of a polyline.

    Returns ``(s, T, N, B)``: cumulative arc length (N,), unit tangents, normals and binormals
    (N,3) with ``B = T x N``. ``n0`` fixes the first normal (projected onto the first normal plane).
    """
    p = np.asarray(points, dtype=np.float64)
    d = np.diff(p, axis=0)
    seg = np.linalg.norm(d, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    T = np.empty_like(p)
    dn = d / np.maximum(seg[:, None], 1e-12)
    T[0] = dn[0]
    T[-1] = dn[-1]
    if len(p) > 2:
        T[1:-1] = normalize(dn[:-1] + dn[1:])
    N = np.empty_like(p)
    n = any_perpendicular(T[0]) if n0 is None else np.asarray(n0, dtype=np.float64)
    n = n - np.dot(n, T[0]) * T[0]
    if np.linalg.norm(n) < 1e-9:
        n = any_perpendicular(T[0])
    N[0] = normalize(n)
    for i in range(1, len(p)):
        # Projection transport: exact enough at the millimetre sampling used for stems.
        v = N[i - 1] - np.dot(N[i - 1], T[i]) * T[i]
        nv = np.linalg.norm(v)
        N[i] = v / nv if nv > 1e-9 else any_perpendicular(T[i])
    B = np.cross(T, N)
    return s, T, N, B


