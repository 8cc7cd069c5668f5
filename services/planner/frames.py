"""The state frame, the robot's body frame and the fixed robot-to-camera transform.

State frame (origin at the contact point p): x = b (heading), y = n x b, z = n (outward normal).
Body frame (``sim.robot``, the bridge): the same origin, x = n, y = b x n, z = b.
The camera (OpenCV: x right, y down, z forward) looks along b with image-up = n, at ``offset_n``
out from the stem and ``offset_b`` along it, tilted by ``pitch_deg`` towards n. A SLAM pose
T_world_camera gives the state as T_world_state = T_world_camera inv(T_state_camera).
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import CameraViewConfig


def state_transform(p: np.ndarray, n: np.ndarray, b: np.ndarray) -> np.ndarray:
    """T_world_state (4x4) of a state (p, n, b); b is re-orthogonalised against n."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    b = np.asarray(b, float) - np.dot(b, n) * n
    b /= np.linalg.norm(b)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = b, np.cross(n, b), n, p
    return T


T_STATE_BODY = np.array([[0.0, 0.0, 1.0, 0.0],
                         [0.0, -1.0, 0.0, 0.0],
                         [1.0, 0.0, 0.0, 0.0],
                         [0.0, 0.0, 0.0, 1.0]])
"""Body axes in the state frame: body x = n = state z, body y = b x n = -state y, body z = b = state x."""


def state_camera(camera: CameraViewConfig) -> np.ndarray:
    """T_state_camera (4x4), fixed by the mount."""
    a = math.radians(camera.pitch_deg)
    z = np.array([math.cos(a), 0.0, math.sin(a)])      # forward: along b, tilted towards n
    y = np.array([math.sin(a), 0.0, -math.cos(a)])     # image down: away from n
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = (camera.offset_b, 0.0, camera.offset_n)
    return T


def camera_poses(p: np.ndarray, n: np.ndarray, b: np.ndarray, camera: CameraViewConfig) -> np.ndarray:
    """T_world_camera (K, 4, 4) for K states given as rows of p, n, b (n, b unit and orthogonal)."""
    p, n, b = (np.asarray(v, float).reshape(-1, 3) for v in (p, n, b))
    S = np.zeros((len(p), 4, 4))
    S[:, :3, 0], S[:, :3, 1], S[:, :3, 2], S[:, :3, 3], S[:, 3, 3] = b, np.cross(n, b), n, p, 1.0
    return S @ state_camera(camera)


def in_frustum(T_world_camera: np.ndarray, target: np.ndarray, camera: CameraViewConfig) -> np.ndarray:
    """Per pose: is ``target`` inside the camera's field of view and range?"""
    T = np.asarray(T_world_camera, float).reshape(-1, 4, 4)
    rel = np.asarray(target, float)[None, :] - T[:, :3, 3]
    q = np.einsum("kji,kj->ki", T[:, :3, :3], rel)  # R^T (t - c): target in camera coordinates
    z = q[:, 2]
    tx = math.tan(math.radians(camera.hfov_deg) / 2)
    ty = math.tan(math.radians(camera.vfov_deg) / 2)
    dist = np.linalg.norm(q, axis=1)
    return (z > 1e-9) & (np.abs(q[:, 0]) <= tx * z) & (np.abs(q[:, 1]) <= ty * z) & \
        (dist >= camera.near) & (dist <= camera.far)


def state_from_camera_pose(T_world_camera: np.ndarray, camera: CameraViewConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, n, b) of the robot whose camera is at ``T_world_camera`` (a SLAM pose)."""
    T = np.asarray(T_world_camera, float) @ np.linalg.inv(state_camera(camera))
    return T[:3, 3].copy(), T[:3, 2].copy(), T[:3, 0].copy()
