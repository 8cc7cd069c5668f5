"""Depth to points: range limits and, when asked, the stereo artifacts of common/depth_artifacts."""

from __future__ import annotations

import numpy as np

from services.slam.backend import DepthFrame, Intrinsics
from services.slam.config import PreprocessConfig
from services.slam.preprocess import DepthProjector


def _leaf_before_a_wall() -> DepthFrame:
    """A leaf at 15 cm before a wall at 40 cm, with a band of flying pixels (depths between
    the two) along the leaf's right edge, as a stereo matcher mixes them."""
    h, w = 120, 160
    z = np.full((h, w), 0.40)
    z[30:90, 40:90] = 0.15
    z[30:90, 90:92] = np.linspace(0.2, 0.35, 2)[None, :]
    k = Intrinsics(110.0, 110.0, (w - 1) / 2, (h - 1) / 2, w, h)
    return DepthFrame(0, 1, k, 10000.0, np.round(z * 10000).astype(np.uint16))


def test_the_artifact_mask_drops_flying_pixels_and_keeps_the_surfaces():
    frame = _leaf_before_a_wall()
    raw = DepthProjector(PreprocessConfig(pixel_stride=1)).points(frame)
    masked = DepthProjector(PreprocessConfig(pixel_stride=1, mask_artifacts=True)).points(frame)

    def between(p):
        return int(np.count_nonzero((p[:, 2] > 0.17) & (p[:, 2] < 0.38)))

    assert between(raw) == 120 and between(masked) == 0
    # the leaf keeps its whole width (the near side of a jump is kept), the wall all but the
    # strips just behind the leaf's edges
    assert np.count_nonzero(np.isclose(masked[:, 2], 0.15)) == 60 * 50
    wall = np.count_nonzero(np.isclose(raw[:, 2], 0.40))
    assert 0.9 * wall < np.count_nonzero(np.isclose(masked[:, 2], 0.40)) < wall
