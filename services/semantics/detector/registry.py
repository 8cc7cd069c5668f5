"""The detector backends by name, and the factory that builds the configured one.

An explicit dict, as the segmenter's: adding a backend is one line here. A backend that cannot
start (the model backend without its file) raises ``DetectorError``.
"""

from __future__ import annotations

from typing import Callable

from common.backends import build_backend
from services.semantics.detector.base import Detector, DetectorError
from services.semantics.detector.config import DetectorBackendConfig


def _blob(config: DetectorBackendConfig) -> Detector:
    from services.semantics.detector.blob import BlobDetector

    return BlobDetector(config.blob)


def _model(config: DetectorBackendConfig) -> Detector:
    from services.semantics.detector.model import load_model

    return load_model(config.model)


BACKENDS: dict[str, Callable[[DetectorBackendConfig], Detector]] = {
    "blob": _blob,    # default: colour contrast + metric size, no weights
    "model": _model,  # a TorchScript detection model from model.path
}

DESCRIPTIONS: dict[str, str] = {
    "blob": "colour blobs whose size in mm (pixels x depth / f) fits a pest kind (no weights)",
    "model": "a TorchScript detector from a local file (model.path); refuses to start without it",
}


def make_detector(config: DetectorBackendConfig | None = None) -> Detector:
    """Build the backend named by ``config.backend``; ``DetectorError`` if it cannot start."""
    config = config or DetectorBackendConfig()
    return build_backend(BACKENDS, config.backend, config, DetectorError, "detector")
