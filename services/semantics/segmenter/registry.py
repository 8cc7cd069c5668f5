"""The backends by name, and the factory that builds the configured one.

An explicit dict (no registration by import side effect): adding a backend is one line here.
Each entry builds its backend from the whole ``SegmenterBackendConfig`` (the service config's ``segmenter`` section) and may raise
``SegmenterError`` when it cannot start (the samclip backend without its weights).
"""

from __future__ import annotations

from typing import Callable

from services.semantics.segmenter.base import Segmenter, SegmenterError
from services.semantics.segmenter.config import SegmenterBackendConfig


def _geometric(config: SegmenterBackendConfig) -> Segmenter:
    from services.semantics.segmenter.backends.geometric import GeometricSegmenter

    return GeometricSegmenter(config.geometric)


def _colour(config: SegmenterBackendConfig) -> Segmenter:
    from services.semantics.segmenter.backends.colour_only import ColourSegmenter

    return ColourSegmenter(config.geometric)


def _samclip(config: SegmenterBackendConfig) -> Segmenter:
    from services.semantics.segmenter.backends.samclip import load_samclip

    return load_samclip(config.samclip)


BACKENDS: dict[str, Callable[[SegmenterBackendConfig], Segmenter]] = {
    "geometric": _geometric,   # default: colour indices + depth geometry, no weights
    "colour": _colour,         # colour indices only: the baseline the geometry is measured against
    "samclip": _samclip,       # the paper's SAM + CLIP, weights from samclip.weights_dir
}

DESCRIPTIONS: dict[str, str] = {
    "geometric": "colour indices for plant, multi-scale depth geometry for stem vs leaf (no weights)",
    "colour": "colour indices only (bark vs foliage); a baseline without geometry",
    "samclip": "SAM automatic masks + CLIP zero-shot classes, p > gate (needs local weights)",
}


def make_segmenter(config: SegmenterBackendConfig | None = None) -> Segmenter:
    """Build the backend named by ``config.backend``; ``SegmenterError`` if it cannot start."""
    config = config or SegmenterBackendConfig()
    try:
        build = BACKENDS[config.backend]
    except KeyError:
        raise SegmenterError(f"unknown segmenter backend {config.backend!r}; known: {', '.join(BACKENDS)}") from None
    return build(config)
