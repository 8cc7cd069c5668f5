"""One interface for every camera source: open, read the next frame, close.

A source returns ``CameraFrame``s (numpy arrays and the metadata of ``common.messages.Frame``);
the node turns them into ``camera/rgbd`` messages at its configured rate. Live sources
(``live = True``) deliver at their own pace and ``read`` blocks for the next frame; replay sources
return the next frame at once and the node paces them.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from common.errors import StembotError
from common.messages import Intrinsics
from common.robot_geometry import default_T_body_camera  # noqa: F401  (re-exported)


class CameraError(StembotError):
    """A camera source cannot deliver (not found, unreadable files, device error)."""


class CameraUnavailable(CameraError):
    """An optional dependency of a source is missing; the text says what to install."""


@dataclass
class CameraFrame:
    stamp_ns: int                    # capture time
    intrinsics: Intrinsics           # of the depth image; RGB is registered to it
    depth_scale: float               # depth units per metre
    depth: np.ndarray                # uint16 HxW, 0 = invalid
    rgb: Optional[np.ndarray] = None  # uint8 HxWx3
    T_body_camera: np.ndarray = field(default_factory=default_T_body_camera)
    truth_T_world_camera: Optional[np.ndarray] = None  # simulator only: ground truth

    def __post_init__(self) -> None:
        if self.depth.dtype != np.uint16 or self.depth.ndim != 2:
            raise CameraError(f"depth must be uint16 HxW, got {self.depth.dtype} {self.depth.shape}")
        if self.rgb is not None and (self.rgb.dtype != np.uint8 or self.rgb.shape != self.depth.shape + (3,)):
            raise CameraError(f"rgb must be uint8 {self.depth.shape + (3,)}, got {self.rgb.dtype} {self.rgb.shape}")


class CameraSource(abc.ABC):
    """Base of the sources. Use as a context manager or call ``open`` / ``close``."""

    name: str = "camera"
    live: bool = False

    def __init__(self) -> None:
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> "CameraSource":
        if not self._open:
            self._do_open()
            self._open = True
        return self

    def close(self) -> None:
        if self._open:
            self._open = False
            self._do_close()

    def read(self, timeout: float = 1.0) -> Optional[CameraFrame]:
        """The next frame, or None when there is none (end of a replay without ``loop``, or no
        frame within ``timeout`` from a live camera)."""
        if not self._open:
            raise CameraError(f"{self.name}: read before open")
        return self._do_read(timeout)

    @abc.abstractmethod
    def _do_open(self) -> None: ...

    @abc.abstractmethod
    def _do_read(self, timeout: float) -> Optional[CameraFrame]: ...

    def _do_close(self) -> None:
        return None

    def __enter__(self) -> "CameraSource":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
