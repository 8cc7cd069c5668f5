"""The Intel RealSense D405's specifications, the one place they are written: the simulated
camera, the bridge's intrinsics and the services' range and field-of-view defaults derive from
these numbers rather than restating them."""

from __future__ import annotations

import math

from common.errors import StembotError
from common.messages import Intrinsics

# fx at 1280x720 gives 2*atan(640/650) = 89 x 58 degrees, the D405's published field of view.
FX_FULL = 650.0
# Resolution -> scale from the 1280x720 calibration. Lower 16:9 modes are binned/scaled; 640x480
# is a 4:3 crop of the scaled sensor (same pixel pitch as 960x720), as on the D4xx family.
MODES: dict[tuple[int, int], float] = {
    (1280, 720): 1.0,
    (848, 480): 848 / 1280,
    (640, 480): 480 / 720,
    (640, 360): 0.5,
    (480, 270): 0.375,
    (424, 240): 424 / 1280,
}
DEPTH_SCALE = 10000.0  # depth units per metre (0.1 mm), the D405's default depth unit
DEFAULT_MODE = (424, 240)  # width, height the stack runs at by default: the smallest mode
HFOV_DEG = 87.0        # published depth field of view, horizontal
VFOV_DEG = 58.0        # ... and vertical
NEAR_M = 0.07          # stereo matching is unreliable nearer than ~7 cm
FAR_M = 0.50           # the ideal range ends at 50 cm (depth error grows with z^2)
BASELINE_M = 0.018     # stereo baseline between the two imagers
SUBPIXEL_SIGMA_PX = 0.08  # disparity RMS, Intel's typical figure on textured targets


def depth_sigma_m(z_m, fx: float, baseline_m: float = BASELINE_M, subpixel_sigma_px: float = SUBPIXEL_SIGMA_PX):
    """Stereo depth noise at depth ``z_m`` (scalar or array): sigma_z = z^2 sigma_d / (f B), because
    depth is f B / disparity and a disparity error of sigma_d pixels spreads it by that much."""
    return z_m * z_m * subpixel_sigma_px / (fx * baseline_m)


class D405ModeError(StembotError, ValueError):
    """The D405 has no such resolution."""


def intrinsics(width: int, height: int) -> Intrinsics:
    """Pinhole intrinsics of one D405 mode, with a small principal-point offset as on real units
    (the optical axis is never dead centre)."""
    if (width, height) not in MODES:
        modes = ", ".join(f"{w}x{h}" for w, h in MODES)
        raise D405ModeError(f"the D405 has no {width}x{height} mode; choose one of {modes}")
    s = MODES[(width, height)]
    return Intrinsics(FX_FULL * s, FX_FULL * s, (width - 1) / 2 + 1.5 * s, (height - 1) / 2 - 1.0 * s,
                      width, height)


def fov_deg(width: int = 1280, height: int = 720) -> tuple[float, float]:
    """Horizontal and vertical field of view of a mode's pinhole model, in degrees."""
    k = intrinsics(width, height)
    return math.degrees(2 * math.atan(width / 2 / k.fx)), math.degrees(2 * math.atan(height / 2 / k.fy))
