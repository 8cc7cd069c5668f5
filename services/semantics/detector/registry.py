"""The detector backends by name, and the factory that builds the configured one.

An explicit dict, as the segmenter's: adding a backend is one line here. A backend that cannot
start (the model backend without its file) raises ``DetectorError``.
"""

from __future__ import annotations

from typing import Callable

from common.backends import build_backend, lazy_backend
from services.semantics.detector.base import Detector, DetectorError
from services.semantics.detector.config import DetectorBackendConfig

BACKENDS: dict[str, Callable[[DetectorBackendConfig], Detector]] = {
    "blob": lazy_backend("services.semantics.detector.blob", "BlobDetector", "blob"),
    "model": lazy_backend("services.semantics.detector.model", "load_model", "model"),
}

DESCRIPTIONS: dict[str, str] = {
    "blob": "colour blobs whose size in mm (pixels x depth / f) fits a pest kind (no weights)",
    "model": "a TorchScript detector from a local file (model.path); refuses to start without it",
}


def make_detector(config: DetectorBackendConfig | None = None) -> Detector:
    """Build the backend named by ``config.backend``; ``DetectorError`` if it cannot start."""
    config = config or DetectorBackendConfig()
    return build_backend(BACKENDS, config.backend, config, DetectorError, "detector")
