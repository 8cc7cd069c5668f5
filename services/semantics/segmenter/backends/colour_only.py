"""Colour-only segmenter: the geometric backend's colour cues without its geometry.

It exists as the baseline that shows what the depth geometry adds (``bench/segmenter.py``
runs both on the same frames): bark-coloured plant pixels are trunk, green ones leaves. On a
plant whose stems are green (``monstera``) it cannot tell stem from leaf at all.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from services.semantics.segmenter import colour as col
from services.semantics.segmenter.base import CameraIntrinsics, SegmentationResult, Segmenter, check_inputs
from services.semantics.segmenter.config import GeometricConfig
from services.semantics.segmenter.vocabulary import LEAVES, NO_LABEL, TRUNK, VOCABULARY

LIGHT = VOCABULARY.index("light")
WALL = VOCABULARY.index("wall")


class ColourSegmenter(Segmenter):
    """Plant by ExG - ExR or bark colour; trunk where bark wins, leaves where foliage wins."""

    name = "colour"

    def __init__(self, config: GeometricConfig | None = None) -> None:
        self.config = config or GeometricConfig()
        self.classes = VOCABULARY

    def segment(self, rgb: Optional[np.ndarray], depth_m: Optional[np.ndarray],
                intrinsics: CameraIntrinsics) -> SegmentationResult:
        h, w = check_inputs(rgb, depth_m, intrinsics)
        index = np.full((h, w), NO_LABEL, np.uint8)
        conf = np.zeros((h, w), np.float32)
        if rgb is None:
            return SegmentationResult(self.classes, index, conf)
        ci = col.colour_indices(rgb)
        veg = col.vegetation_score(ci, self.config.exgr_offset, self.config.min_saturation)
        bark = col.bark_score(ci, min_saturation=self.config.min_saturation)
        light = col.light_mask(ci)
        p_plant = np.maximum(veg, bark)
        plant = (p_plant > 0.5) & ~light
        if depth_m is not None:
            z = np.nan_to_num(depth_m, nan=0.0)
            in_range = (z >= self.config.min_depth_m) & (z <= self.config.max_depth_m)
        else:
            in_range = np.ones((h, w), bool)
        stem = plant & (bark > veg)
        leaf = plant & ~stem
        index[stem], conf[stem] = TRUNK, (bark / np.maximum(bark + veg, 1e-6))[stem]
        index[leaf], conf[leaf] = LEAVES, (veg / np.maximum(bark + veg, 1e-6))[leaf]
        index[light], conf[light] = LIGHT, 0.9
        bg = in_range & ~plant & ~light
        index[bg], conf[bg] = WALL, (1.0 - p_plant)[bg]
        low = conf < self.config.min_confidence
        index[low], conf[low] = NO_LABEL, 0.0
        return SegmentationResult(self.classes, index, conf.astype(np.float32))
