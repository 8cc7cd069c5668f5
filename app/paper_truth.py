"""The simulator's own answer to "did the robot see the target?" at the end of a visibility
mission, and to "is it there?" at the end of a state goal.

The planner declares a visibility goal reached on its live map, which holds only what the camera
has seen: a leaf that was never mapped cannot occlude there. The bench does not take that on
trust: the robot's true final camera pose (``sim/truth``) is checked against the plant itself,
the target projecting into the D405 image within its range with no surface in between, and a
"reached" the truth does not confirm is counted as a failure (cause ``TARGET_NOT_SEEN``). A state
goal's "reached" counts only when the true body ends within ``STATE_GOAL_TOLERANCE_M`` of it
(cause ``NOT_AT_GOAL``).
No bus, no I/O: it runs on what the mission logged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_NOT_SEEN = "target_not_seen"
"""The bench's cause for a visibility goal the planner reached that the truth does not confirm."""
NOT_AT_GOAL = "not_at_goal"
"""The bench's cause for a state goal the planner reached while the true body stands elsewhere."""
STATE_GOAL_TOLERANCE_M = 0.03
"""How far the true body may end from a state goal: the planner's d_goal (10 mm on its map) plus
what SLAM and the map may be off after a 30 cm climb."""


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


def final_body_error(goal, truth: dict[int, tuple[int, np.ndarray]]) -> float | None:
    """How far (m) the robot's body ended from a state goal, from the camera's last true pose
    (``MissionLog.truth``) and the mount; None without a truth pose."""
    from sim.robot import default_T_body_camera

    if not truth:
        return None
    _, T = truth[max(truth)]
    body = np.asarray(T, float) @ np.linalg.inv(default_T_body_camera())
    return float(np.linalg.norm(body[:3, 3] - np.asarray(goal, float).reshape(3)))
