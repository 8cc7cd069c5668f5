"""The segmenter interface: one method, one result type, one error type.

Every backend (the weight-free geometric one, SAM + CLIP, a user's own) implements
``Segmenter.segment(rgb, depth_m, intrinsics) -> SegmentationResult``. The result is exactly the
payload of the ``semantics/labels`` message (classes, index image with 255 = none, confidence),
so the node only stamps it with the frame's sequence number and time.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Optional, Protocol

import numpy as np

from common.errors import StembotError
from services.semantics.segmenter.vocabulary import NO_LABEL


class SegmenterError(StembotError):
    """Input a segmenter cannot work on (wrong shape, dtype, intrinsics), or a backend that
    cannot start (missing weights, missing packages). The text says what was expected."""


class CameraIntrinsics(Protocol):
    """Pinhole intrinsics of the depth image: ``common.messages.Intrinsics`` (the one record of
    them, also for callers without a message at hand) or anything with the same attributes."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class SegmentationResult:
    """Per-pixel labels of one image.

    ``classes`` names the class of each index value; ``index`` is uint8 HxW with ``NO_LABEL``
    (255) where the backend makes no claim; ``confidence`` is float32 HxW in [0, 1], the
    backend's probability of the class it wrote (0 where the index is 255).
    """

    classes: tuple[str, ...]
    index: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        if self.index.dtype != np.uint8 or self.index.ndim != 2:
            raise SegmenterError(f"index must be uint8 HxW, got {self.index.dtype} {self.index.shape}")
        if self.confidence.dtype != np.float32 or self.confidence.shape != self.index.shape:
            raise SegmenterError(
                f"confidence must be float32 {self.index.shape}, got {self.confidence.dtype} {self.confidence.shape}")
        if len(self.classes) >= NO_LABEL:
            raise SegmenterError("at most 254 classes")
        if ((self.index != NO_LABEL) & (self.index >= len(self.classes))).any():
            raise SegmenterError("index holds a class number beyond the class list")

    def mask(self, name: str) -> np.ndarray:
        """Boolean HxW mask of the pixels labelled ``name`` (all False if the class is unknown)."""
        if name not in self.classes:
            return np.zeros(self.index.shape, bool)
        return self.index == self.classes.index(name)


class Segmenter(abc.ABC):
    """A backend that turns one RGB(-D) image into per-pixel labels. Pure computation, no I/O."""

    #: registry name of the backend, written into the ``backend`` field of each Labels message
    name: str = ""

    @abc.abstractmethod
    def segment(self, rgb: Optional[np.ndarray], depth_m: Optional[np.ndarray],
                intrinsics: CameraIntrinsics) -> SegmentationResult:
        """Label one image. ``rgb`` is uint8 HxWx3 (or None when the camera sends none),
        ``depth_m`` float HxW in metres with 0 or NaN for invalid pixels (or None), both
        registered to ``intrinsics``. Raises ``SegmenterError`` on input it cannot use."""


def check_inputs(rgb: Optional[np.ndarray], depth_m: Optional[np.ndarray],
                 intrinsics: CameraIntrinsics) -> tuple[int, int]:
    """Validate an image pair against the intrinsics and return (height, width)."""
    try:
        w, h = int(intrinsics.width), int(intrinsics.height)
        fx, fy = float(intrinsics.fx), float(intrinsics.fy)
        float(intrinsics.cx), float(intrinsics.cy)
    except (AttributeError, TypeError, ValueError) as exc:
        raise SegmenterError(f"intrinsics need fx, fy, cx, cy, width, height ({exc})") from None
    if not (w > 0 and h > 0 and fx > 0 and fy > 0):
        raise SegmenterError(f"intrinsics need positive size and focal lengths, got {w}x{h} f=({fx}, {fy})")
    if rgb is None and depth_m is None:
        raise SegmenterError("segment() needs an RGB image, a depth image or both")
    if rgb is not None:
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise SegmenterError(f"rgb must be uint8 HxWx3, got {getattr(rgb, 'dtype', type(rgb))} "
                                 f"{getattr(rgb, 'shape', '')}")
        if rgb.shape[:2] != (h, w):
            raise SegmenterError(f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but intrinsics say {w}x{h}")
    if depth_m is not None:
        if not isinstance(depth_m, np.ndarray) or depth_m.dtype.kind != "f" or depth_m.ndim != 2:
            raise SegmenterError(f"depth_m must be float HxW in metres, got {getattr(depth_m, 'dtype', type(depth_m))} "
                                 f"{getattr(depth_m, 'shape', '')}")
        if depth_m.shape != (h, w):
            raise SegmenterError(f"depth is {depth_m.shape[1]}x{depth_m.shape[0]} but intrinsics say {w}x{h}")
    return h, w
