"""Frames from an MCAP recording made by ``stembot record`` (``common.recording``).

Every ``camera/rgbd`` payload in the file (or those on ``topic``) is decoded into a ``Frame``
(by ``common.datasets.mcap_frames``, the project's one reader of frames from a recording) and
handed on with its original capture time and metadata. A payload that does not decode is
skipped and counted (``bad``), never fatal.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional

from common.datasets import DatasetError, mcap_frames
from common.messages import Frame
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource


class McapFrames(CameraSource):
    name = "mcap"
    live = False

    def __init__(self, path: str | Path, loop: bool = True, topic: str = ""):
        super().__init__()
        self.path, self.loop, self.topic = Path(path), loop, topic
        self.bad = 0
        self._it: Optional[Iterator] = None

    def _keys(self) -> list[str]:
        return [self.topic] if self.topic else ["stembot/*/camera/rgbd"]

    def _do_open(self) -> None:
        if not self.path.is_file():
            raise CameraError(f"recording {str(self.path)!r} does not exist")
        self._it = self._frames()
        self._first = True

    def _count_bad(self, exc: Exception) -> None:
        self.bad += 1

    def _frames(self) -> Iterator[Frame]:
        while True:
            found = False
            try:
                for frame in mcap_frames(self.path, self._keys(), on_bad=self._count_bad, increasing=False):
                    found = True
                    yield frame
            except DatasetError as exc:
                raise CameraError(str(exc)) from None
            if not found:
                raise CameraError(f"{self.path}: no decodable camera/rgbd frames")
            if not self.loop:
                return

    def _do_read(self, timeout: float) -> Optional[CameraFrame]:
        assert self._it is not None
        f = next(self._it, None)
        if f is None:
            return None
        return CameraFrame(f.stamp_ns, f.intrinsics, f.depth_scale, f.depth, f.rgb, f.T_body_camera)
