"""The docking test on the robot's own measured pose before it climbs into a branch switch.

The graph applies the paper's branch-transition test (|(b x n) . b'| < epsilon) to map states,
but the robot is not on a map state: the start node is the nearest centroid facing within 45
degrees of it, and a yaw the planner made (or slip) leaves its real normal up to that far off the
node's. At a junction the body pivots onto the branch only if its own normal passes the test when
its upper wheels meet the branch, a wheel base before the contact point gets there; otherwise the
wheels jam against the branch (the simulator's docking stall, a real robot's too). So before an UP
that leads into a switch, the robot yaws until its own normal faces the branch, and in reach of
the switch it does not yaw away from facing it (only facing it does the body pivot onto a branch
that leaves sideways; a plan's yaw there, from map states whose blended crease headings pass the
graph's test, and the yaw back to face the branch made a LEFT / RIGHT limit cycle).
"""

from __future__ import annotations

import math

import numpy as np

SWITCH_COS = 0.5
"""A path state whose heading is more than 60 degrees off the start's (the stem under the robot)
counts as on the branch (a crease's blended headings in between are not the branch's axis)."""


CONTINUE_M = (0.035, 0.05)
"""A junction's parent stem goes on straight past the switch: the mapped stem 35-50 mm beyond it
along the parent's axis is centred on that axis (within a stem radius: the camera maps only its
own side, whose centroid lies ~0.64 r off). A bend's stem has left the old axis by then (by d^2 / 2R:
12-25 mm on the traversal bench's 50 mm curve), and the body follows a bend on its chord
(``sim/robot.py``): no docking, no yaw to face anything."""


def branch_heading(points: np.ndarray, headings: np.ndarray, b: np.ndarray,
                   lookahead_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(parent axis, branch axis, switch point) where the path ahead switches onto a branch within
    ``lookahead_m`` of path length, or None when it switches no branch that soon. The parent axis
    is the mean heading of the path's states before the switch (signed along the robot's heading
    ``b``; the switch is where the path's heading leaves the start's by more than 60 degrees), the
    branch axis the mean heading past it over one more look-ahead (signed along the
    path's progress), given across the parent axis (the part that decides the docking). The
    parent axis, not the body's heading: the body leans back off the stem and, once its upper
    wheels are on the branch, pitches over, both turns in the n-b plane that leave the yaw about
    the parent's axis as it was."""
    pts = np.asarray(points, float)
    hs = np.asarray(headings, float)
    if len(pts) < 2:
        return None
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    ref = hs[0] if float(hs[0] @ b) >= 0 else -hs[0]  # the stem under the start, not the body's pitch
    off = np.abs(hs @ ref) < SWITCH_COS
    first = np.flatnonzero(off & (along <= lookahead_m))
    if not len(first):
        return None
    k = int(first[0])
    before = hs[:k] if k > 0 else ref[None, :]
    axis = (before * np.where(before @ ref >= 0, 1.0, -1.0)[:, None]).sum(axis=0)
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    window = off & (along >= along[k]) & (along <= along[k] + lookahead_m)
    hw = hs[window]
    progress = pts[min(len(pts) - 1, k + 1)] - pts[k]
    if np.linalg.norm(progress) < 1e-9:
        progress = hw[0]
    hw = hw * np.where(hw @ progress >= 0, 1.0, -1.0)[:, None]
    mean = hw.sum(axis=0)
    mean = mean - float(mean @ axis) * axis
    norm = float(np.linalg.norm(mean))
    return None if norm < 1e-9 else (axis, mean / norm, pts[k])


def docking_yaw(n: np.ndarray, b: np.ndarray, branch: np.ndarray, limit: float) -> float | None:
    """The signed yaw (radians, LEFT positive: it moves the contact along b x n) that turns the
    robot's normal ``n`` to face the ``branch`` axis (given across the robot's axis ``b``), when
    its docking value |(b x n) . branch| is ``limit`` or more and the branch leaves on the robot's
    side (within 90 degrees of ``n``; from the far side the body passes it); else None."""
    n, b, u = (np.asarray(v, float) for v in (n, b, branch))
    m = np.cross(b, n)
    if float(u @ n) <= 0.0 or abs(float(m @ u)) < limit:
        return None
    return math.atan2(float(u @ m), float(u @ n))


def faces(n: np.ndarray, b: np.ndarray, branch: np.ndarray, limit: float) -> bool:
    """Does a robot with normal ``n`` on axis ``b`` face the ``branch`` well enough to pivot onto
    it: the branch on its side and its docking value |(b x n) . branch| below ``limit``?"""
    n, b, u = (np.asarray(v, float) for v in (n, b, branch))
    return float(u @ n) > 0.0 and abs(float(np.cross(b, n) @ u)) < limit


def yawed(n: np.ndarray, b: np.ndarray, angle: float) -> np.ndarray:
    """The normal ``n`` after a yaw of ``angle`` about the axis ``b`` (LEFT positive: towards b x n)."""
    n, b = np.asarray(n, float), np.asarray(b, float)
    return math.cos(angle) * n + math.sin(angle) * np.cross(b, n)


def parent_continues(points: np.ndarray, tree, centre: np.ndarray, axis: np.ndarray, at: np.ndarray,
                     radius: float, min_points: int = 3) -> bool:
    """Does the parent stem go on straight past the switch point ``at``: mapped stem ``CONTINUE_M``
    beyond it along ``axis``, centred within ``radius`` on the axis line through ``centre`` (the
    stem's centre under the robot)? A junction, not a bend."""
    lo, hi = CONTINUE_M
    axis = np.asarray(axis, float)
    reach = 2.0 * radius + 0.003
    mid = np.asarray(at, float) + 0.5 * (lo + hi) * axis
    idx = np.asarray(tree.query_ball_point(mid, math.hypot(0.5 * (hi - lo), 2.0 * reach)), dtype=np.int64)
    if len(idx) < min_points:
        return False
    pts = np.asarray(points, float)[idx]
    t = (pts - at) @ axis
    rel = pts - centre
    lateral = rel - (rel @ axis)[:, None] * axis
    keep = (t >= lo) & (t <= hi) & (np.linalg.norm(lateral, axis=1) <= reach)
    if int(keep.sum()) < min_points:
        return False
    return float(np.linalg.norm(lateral[keep].mean(axis=0))) <= radius
