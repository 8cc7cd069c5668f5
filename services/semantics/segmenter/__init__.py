"""The segmenter: RGB(-D) frames in, per-pixel class labels out (the ``semantics/labels`` contract).

``make_segmenter(SegmenterBackendConfig(backend=...))`` builds a backend from ``registry.BACKENDS``;
every backend implements ``Segmenter.segment(rgb, depth_m, intrinsics) -> SegmentationResult``.
"""

from services.semantics.segmenter.base import SegmentationResult, Segmenter, SegmenterError
from services.semantics.segmenter.config import SegmenterBackendConfig
from services.semantics.segmenter.registry import BACKENDS, make_segmenter
from services.semantics.segmenter.vocabulary import NO_LABEL, VOCABULARY

__all__ = ["BACKENDS", "NO_LABEL", "VOCABULARY", "SegmentationResult", "Segmenter", "SegmenterBackendConfig",
           "SegmenterError", "make_segmenter"]
