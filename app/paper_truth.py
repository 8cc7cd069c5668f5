"""The simulator's own answer to "did the robot see the target?" at the end of a visibility mission.

The planner declares a visibility goal reached on its live map, which holds only what the camera
has seen: a leaf that was never mapped cannot occlude there. The bench does not take that on
trust: the robot's true final camera pose (``sim/truth``) is checked against the plant itself,
the target projecting into the D405 image within its range with no surface in between, and a
"reached" the truth does not confirm is counted as a failure (cause ``TARGET_NOT_SEEN``).
No bus, no I/O: it runs on what the mission logged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_NOT_SEEN = "target_not_seen"
"""The bench's cause for a visibility goal the planner reached that the truth does not confirm."""


@dataclass(frozen=True)
class ViewCheckConfig:
    """The D405 as the bridge's simulator renders it (``services/bridge/config.py``)."""

    width: int = 424
    height: int = 240
    near_m: float = 0.07
    far_m: float = 0.50


def camera_sees(scene, T_world_camera: np.ndarray, target, cfg: ViewCheckConfig | None = None) -> bool:
    """True when ``target`` projects into the image, lies within the depth range, and the first
    surface along the ray from the camera lies beyond it (``sim.scene.Scene.first_hit``)."""
    from sim.camera import d405_intrinsics

    cfg = cfg or ViewCheckConfig()
    T = np.asarray(T_world_camera, float)
    t = np.asarray(target, float).reshape(3)
    q = T[:3, :3].T @ (t - T[:3, 3])
    dist = float(np.linalg.norm(q))
    if q[2] <= 0 or not (cfg.near_m <= dist <= cfg.far_m):
        return False
    k = d405_intrinsics(cfg.width, cfg.height)
    u, v = k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy
    if not (0 <= u < k.width and 0 <= v < k.height):
        return False
    hit, _ = scene.first_hit(T[:3, 3], t - T[:3, 3], dist - 1e-3)
    return hit is None


def final_view_seen(plant, target, truth: dict[int, tuple[int, np.ndarray]]) -> bool | None:
    """Whether the camera's last true pose of a mission (``MissionLog.truth``: seq -> (stamp,
    T_world_camera)) sees ``target`` on ``plant``; None without a truth pose."""
    from sim.scene import make_scene

    if not truth:
        return None
    _, T = truth[max(truth)]
    return camera_sees(make_scene(plant, background=None), T, target)
