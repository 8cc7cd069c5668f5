"""Colour indices for vegetation against background, and a bark cue.

Indices on chromatic coordinates r, g, b = R, G, B / (R + G + B) (Woebbecke et al. 1995,
Meyer & Neto 2008): they are insensitive to brightness, which varies a lot under a canopy.

- ExG  = 2g - r - b          green excess, > 0 on foliage
- ExR  = 1.4r - g            red excess, > 0 on soil, bark, wood
- ExGR = ExG - ExR           vegetation if > 0 (Meyer & Neto's zero threshold)
- CIVE = 0.441R - 0.811G + 0.385B + 18.787 (0-255 values): lower is greener
- NDI  = (G - R) / (G + R)   normalised difference

A climbable trunk is often not green at all (bark), so "plant" is green vegetation *or* bark:
a warm hue (red above blue, red at least green minus a margin) with some saturation, which grey
walls, white curtains, metal grates and lamps do not have. Lamps are saturated-bright pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ColourIndices:
    """Per-pixel indices of one RGB image (float32 HxW each)."""

    exg: np.ndarray
    exr: np.ndarray
    exgr: np.ndarray
    cive: np.ndarray
    ndi: np.ndarray
    saturation: np.ndarray  # HSV saturation, 0-1
    value: np.ndarray       # HSV value (max channel), 0-1
    warmth: np.ndarray      # (R - B) / (R + G + B): > 0 for bark and wood, ~0 for grey
    redness: np.ndarray     # (R - G) / (R + G + B): > 0 for brown bark, < 0 for foliage


def colour_indices(rgb: np.ndarray) -> ColourIndices:
    """All indices of a uint8 HxWx3 RGB image."""
    f = rgb.astype(np.float32)
    R, G, B = f[..., 0], f[..., 1], f[..., 2]
    s = R + G + B + 1e-6
    r, g, b = R / s, G / s, B / s
    exg = 2 * g - r - b
    exr = 1.4 * r - g
    mx = np.max(f, axis=-1)
    mn = np.min(f, axis=-1)
    return ColourIndices(
        exg=exg, exr=exr, exgr=exg - exr,
        cive=0.441 * R - 0.811 * G + 0.385 * B + 18.787,
        ndi=(G - R) / (G + R + 1e-6),
        saturation=(mx - mn) / (mx + 1e-6),
        value=mx / 255.0,
        warmth=(R - B) / s,
        redness=(R - G) / s,
    )


def vegetation_score(ci: ColourIndices, exgr_offset: float = -0.06, min_saturation: float = 0.15,
                     scale: float = 0.03) -> np.ndarray:
    """Soft vegetation membership in [0, 1]: a logistic of ExG - ExR around ``exgr_offset``, times
    a saturation gate (dark, grey pixels have noisy chromaticity that can read as green)."""
    g = 1.0 / (1.0 + np.exp(-(ci.exgr - exgr_offset) / scale))
    s = 1.0 / (1.0 + np.exp(-(ci.saturation - min_saturation) / scale))
    return g * s


def bark_score(ci: ColourIndices, min_warmth: float = 0.04, min_saturation: float = 0.12,
               min_redness: float = 0.0, scale: float = 0.015) -> np.ndarray:
    """Soft bark membership in [0, 1]: a warm hue (red above blue), red not below green (so not
    foliage), and some saturation (so not a grey wall): brown, tan, grey-brown, reddish bark."""
    w = 1.0 / (1.0 + np.exp(-(ci.warmth - min_warmth) / scale))
    s = 1.0 / (1.0 + np.exp(-(ci.saturation - min_saturation) / scale))
    r = 1.0 / (1.0 + np.exp(-(ci.redness - min_redness) / scale))
    return w * s * r


def light_mask(ci: ColourIndices, min_value: float = 0.97, max_saturation: float = 0.08) -> np.ndarray:
    """Lamps and blown-out highlights: near-white, unsaturated pixels."""
    return (ci.value >= min_value) & (ci.saturation <= max_saturation)
