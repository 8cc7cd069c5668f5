"""Fixed geometry of the STEMbot body that every part shares: the camera mount.

Body frame (the bridge, the simulator, the planner): origin at the drive-wheel contact on the
stem surface, x out of the stem (the surface normal), z along the stem (the heading), y = z x x.
"""

from __future__ import annotations

import numpy as np


WHEEL_BASE_M = 0.050
"""Drive wheels (the body origin) to the pitch/yaw wheels along the stem: the chord the body
rides on a bend or round a corner (the simulator's robot and SLAM's surface following)."""


MOUNT_OUT_M = 0.030
"""The D405's optical centre out from the stem surface (body x, the surface normal)."""
MOUNT_UP_M = 0.050
"""... and up the stem (body z, the heading)."""
MOUNT_TILT_RAD = 0.2
"""... and its tilt towards the stem, so the stem ahead is in view."""


def default_T_body_camera(tilt: float = MOUNT_TILT_RAD,
                          offset: tuple[float, float, float] = (MOUNT_OUT_M, 0.0, MOUNT_UP_M)) -> np.ndarray:
    """The D405 mount: 3 cm off the stem surface, 5 cm up the stem, looking along it and tilted
    ``tilt`` rad towards it, so the stem ahead runs up the image from its bottom edge (the
    paper's Fig. "perception"); image down (camera +y) points towards the stem. The planner's
    ``CameraViewConfig`` (offset_n, offset_b, pitch_deg) describes the same mount in its state
    frame, from the ``MOUNT_*`` constants above."""
    xb, zb = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    zc = np.cos(tilt) * zb - np.sin(tilt) * xb
    yc = -(np.cos(tilt) * xb + np.sin(tilt) * zb)
    xc = np.cross(yc, zc)
    T = np.eye(4)
    T[:3, :3] = np.stack([xc, yc, zc], 1)
    T[:3, 3] = offset
    return T


TOF_HEIGHT_M = 0.035
"""The VL6180X's window up the body from the drive-wheel contact (body z), below the upper wheels."""
TOF_STANDOFF_M = 0.012
"""... and out from the stem surface at zero pitch (body x); its beam points back at the stem (-x)."""


def pitch_from_tof(distance_m: float) -> float:
    """The body pitch about the drive wheels (positive: the top tilts away from the stem) at
    which the ToF beam meets a straight stem after ``distance_m``: the window sits
    ``TOF_STANDOFF_M`` out and ``TOF_HEIGHT_M`` up, so the range is standoff + height tan(pitch)."""
    return float(np.arctan2(distance_m - TOF_STANDOFF_M, TOF_HEIGHT_M))
