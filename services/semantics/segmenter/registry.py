"""The backends by name, and the factory that builds the configured one.

An explicit dict (no registration by import side effect): adding a backend is one line here.
Each entry builds its backend from the whole ``SegmenterBackendConfig`` (the service config's ``segmenter`` section) and may raise
``SegmenterError`` when it cannot start (the samclip backend without its weights).
"""

from __future__ import annotations

from typing import Callable

from common.backends import build_backend, lazy_backend
from services.semantics.segmenter.base import Segmenter, SegmenterError
from services.semantics.segmenter.config import SegmenterBackendConfig

BACKENDS: dict[str, Callable[[SegmenterBackendConfig], Segmenter]] = {
    "geometric": lazy_backend("services.semantics.segmenter.backends.geometric", "GeometricSegmenter", "geometric"),
    "colour": lazy_backend("services.semantics.segmenter.backends.colour_only", "ColourSegmenter", "geometric"),
    "samclip": lazy_backend("services.semantics.segmenter.backends.samclip", "load_samclip", "samclip"),
}

DESCRIPTIONS: dict[str, str] = {
    "geometric": "colour indices for plant, multi-scale depth geometry for stem vs leaf (no weights)",
    "colour": "colour indices only (bark vs foliage); a baseline without geometry",
    "samclip": "SAM automatic masks + CLIP zero-shot classes, p > gate (needs local weights)",
}


def make_segmenter(config: SegmenterBackendConfig | None = None) -> Segmenter:
    """Build the backend named by ``config.backend``; ``SegmenterError`` if it cannot start."""
    config = config or SegmenterBackendConfig()
    return build_backend(BACKENDS, config.backend, config, SegmenterError, "segmenter")
