"""Rigid transforms, rotations and unit quaternions: the project's one home for rotation maths
(axis-angle, the rotation between two directions, interpolation) and for the conversion between
rotation matrices and ``(qx, qy, qz, qw)`` quaternions (TUM trajectories, the simulator's poses,
Foxglove), and the SE(3) exponential and logarithm maps that SLAM's registration and pose graph
use: twists are ``[v (3), w (3)]`` (translation first), and ``se3_exp(xi)`` is the 4x4 matrix whose
rotation is ``Rodrigues(w)`` and translation ``V(w) v``, as in Barfoot's and Sola's notes.

Quaternions are Hamilton, scalar last, as TUM files, scipy and ROS write them. Numpy only, so
the simulator and the readers do not pay for importing scipy.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def make_T(R: np.ndarray, t: Sequence[float] | np.ndarray) -> np.ndarray:
    """The 4x4 transform of rotation ``R`` and translation ``t``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def quaternion_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion ``(qx, qy, qz, qw)``, normalised first (files round it)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(qx, qy, qz, qw)``, ``qw >= 0``, of a rotation matrix. Shepperd's method:
    it divides by the largest of the four candidates, so it stays exact near 180 degrees."""
    m = np.asarray(R, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.asarray(q) / np.linalg.norm(q)
    return -out if out[3] < 0 else out


# ----------------------------------------------------------------------------- rotations
# Scalar code on 3-vectors: the simulator calls these per stem sample and per robot step.


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~10x more on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def unit3(v) -> np.ndarray:
    """``v`` scaled to unit length (``v`` itself when it is ~0, so a degenerate input stays finite)."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return v / n if n > 1e-12 else v


def any_perpendicular(t: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``t``, preferring world +x (so vertical stems start at x)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    v = ref - np.dot(ref, t) * t
    return v / max(float(np.linalg.norm(v)), 1e-12)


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
    """Rodrigues rotation matrix of ``angle`` rad about ``axis`` (normalised first)."""
    k = unit3(np.asarray(axis, float))
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def rot_y(angle: float) -> np.ndarray:
    """Rotation by ``angle`` about +y."""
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


# -- SE(3): exponential and logarithm maps, inverses, pose distances ---------------------------
def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    cos = np.clip((np.trace(R) - 1.0) * 0.5, -1.0, 1.0)
    theta = float(np.arccos(cos))
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * vee
    if np.pi - theta < 1e-5:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        A = (R + np.eye(3)) * 0.5
        axis = np.sqrt(np.clip(np.diag(A), 0.0, None))
        i = int(np.argmax(axis))
        axis = A[i] / max(axis[i], 1e-12)
        axis /= np.linalg.norm(axis)
        if np.dot(axis, vee) < 0:
            axis = -axis
        return axis * theta
    return theta / (2.0 * np.sin(theta)) * vee


def _V(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-9:
        return np.eye(3) + 0.5 * K
    return (np.eye(3) + (1 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * (K @ K))


def se3_exp(xi: np.ndarray) -> np.ndarray:
    xi = np.asarray(xi, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[3:])
    T[:3, 3] = _V(xi[3:]) @ xi[:3]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    w = so3_log(T[:3, :3])
    v = np.linalg.solve(_V(w), T[:3, 3])
    return np.concatenate([v, w])


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, no general matrix inverse)."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix (atan2 form: exact near 0 and pi, unlike arccos)."""
    R = R[:3, :3]
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.arctan2(s, (np.trace(R) - 1.0) * 0.5))


def pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(translation distance m, rotation angle rad) between two poses."""
    D = inv(A) @ B
    return float(np.linalg.norm(D[:3, 3])), rotation_angle(D)


def orthonormalise(T: np.ndarray) -> np.ndarray:
    """Project the rotation block back onto SO(3) (accumulated products drift off it)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = T.copy()
    out[:3, :3] = R
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]
