"""The detector interface: one method, one result type, one error type.

Every backend implements ``Detector.detect(rgb, depth_m, intrinsics) -> list[PestDetection]``.
A result is exactly one ``common.messages.Detection`` (box, class, confidence, depth, size), so
the node only adds the frame's seq, stamp and intrinsics.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from common.errors import StembotError
from common.messages import Detection


class DetectorError(StembotError):
    """Input a detector cannot work on (shape, dtype, no RGB), or a backend that cannot start
    (no model file, missing packages, a model whose output breaks the contract)."""


@dataclass(frozen=True)
class PestDetection:
    """One pest group in an image: box (x0, y0, x1, y1 pixels, x1/y1 exclusive), class name,
    confidence in [0, 1], median surface depth of the box (0: none) and its size in metres
    (the group's longest extent from the box and the depth; 0 unknown)."""

    label: str
    box: tuple[float, float, float, float]
    confidence: float
    depth_m: float = 0.0
    size_m: float = 0.0

    def message(self) -> Detection:
        return Detection(label=self.label, box=np.asarray(self.box, np.float64), confidence=float(self.confidence),
                         depth_m=float(self.depth_m), size_m=float(self.size_m))


class Detector(abc.ABC):
    """A pest detector backend."""

    name: str = "detector"
    classes: tuple[str, ...] = ()

    @abc.abstractmethod
    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None, intrinsics) -> list[PestDetection]:
        """The pests in one registered RGB-D image (``depth_m`` float metres, 0 = invalid)."""


def check_inputs(rgb, depth_m, intrinsics) -> None:
    """One ``DetectorError`` for images a backend cannot use."""
    if rgb is None:
        raise DetectorError("the detector needs the RGB image; this frame has none")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DetectorError(f"rgb must be HxWx3 uint8, got {rgb.shape} {rgb.dtype}")
    if (rgb.shape[1], rgb.shape[0]) != (intrinsics.width, intrinsics.height):
        raise DetectorError(f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but the intrinsics say "
                            f"{intrinsics.width}x{intrinsics.height}")
    if depth_m is not None and np.asarray(depth_m).shape != rgb.shape[:2]:
        raise DetectorError(f"depth {np.asarray(depth_m).shape} and rgb {rgb.shape[:2]} differ")
