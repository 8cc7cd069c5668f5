"""Branch-transition geometry (the paper's Fig. branch-transition).

The robot grips its stem between grooved wheels with its body on one side. At a junction it can
only roll onto the other branch by pitching over, i.e. when the new branch heading ``b_next``
lies near the plane spanned by its heading ``b`` and surface normal ``n``: with the transverse
vector ``m = b x n`` the switch is possible when ``|m . b_next| < epsilon`` (the planner's rule
and threshold, 0.40). A branch leaving sideways (in the plane of the wheels) would have to pass
through a wheel: refused.
"""

from __future__ import annotations

import numpy as np

from .frames import normalize


def docking_value(b: np.ndarray, n: np.ndarray, b_next: np.ndarray) -> float:
    """``|m . b_next|`` with ``m = b x n``: 0 for an in-plane branch, 1 for a sideways one."""
    return float(abs(np.dot(np.cross(b, n), normalize(b_next))))


def docking_ok(b: np.ndarray, n: np.ndarray, b_next: np.ndarray, epsilon: float = 0.40) -> bool:
    return docking_value(b, n, b_next) < epsilon


def radial_direction(t: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit direction, perpendicular to parent tangent ``t``, towards which child ``d`` leaves."""
    u = d - np.dot(d, t) * t
    nu = np.linalg.norm(u)
    return u / nu if nu > 1e-9 else np.zeros(3)


def inner_corner(r_parent: float, r_child: float, angle: float) -> tuple[float, float]:
    """Where the two surfaces meet on the side the child leaves towards.

    Returns ``(x, y)``: the meeting line is ``x`` along the parent axis from the junction
    (negative: below it) and ``y`` along the child axis from its base. At 90 degrees and equal
    radii it is ``(-r, r)``: the robot pivots about that corner onto the branch's underside.
    """
    a = float(np.clip(angle, np.radians(8.0), np.pi - np.radians(8.0)))
    y = (r_parent - r_child * np.cos(a)) / np.sin(a)
    x = y * np.cos(a) - r_child * np.sin(a)
    return float(np.clip(x, -0.05, 0.05)), float(np.clip(y, 0.0, 0.05))
