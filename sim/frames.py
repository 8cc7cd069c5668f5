"""Small rigid-body and curve-frame helpers (numpy only).

Rotation-minimising frames along a polyline let an angle around a stem keep its meaning as the
stem bends: the robot's ``angle`` is measured from the frame's normal ``N`` towards ``B = t x N``,
so a positive angle is counter-clockwise seen from the distal end.
"""

from __future__ import annotations

import math

import numpy as np


def normalize(v: np.ndarray, axis: int = -1) -> np.ndarray:
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, 1e-12)


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~10x more on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def unit3(v) -> np.ndarray:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return v / n if n > 1e-12 else v


def any_perpendicular(t: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``t``, preferring world +x (so vertical stems start at x)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return normalize(ref - np.dot(ref, t) * t)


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


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation (3x3) taking unit vector ``a`` onto unit vector ``b``."""
    a = unit3(np.asarray(a, float))
    b = unit3(np.asarray(b, float))
    v = cross3(a, b)
    c = float(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
    sn = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if sn < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = any_perpendicular(a)
        return axis_angle(axis, np.pi)
    return axis_angle(v / sn, np.arctan2(sn, c))


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix."""
    k = unit3(np.asarray(axis, float))
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def slerp_rotation(R0: np.ndarray, R1: np.ndarray, u: float) -> np.ndarray:
    """Geodesic interpolation between two rotations, ``u`` in [0, 1]."""
    Rd = R0.T @ R1
    c = np.clip((np.trace(Rd) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arccos(c)
    if ang < 1e-9:
        return R0.copy()
    w = np.array([Rd[2, 1] - Rd[1, 2], Rd[0, 2] - Rd[2, 0], Rd[1, 0] - Rd[0, 1]])
    if np.linalg.norm(w) < 1e-9:  # 180 degrees: axis from the symmetric part
        M = (Rd + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
    else:
        axis = w
    return R0 @ axis_angle(axis, u * ang)
