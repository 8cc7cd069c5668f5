"""Frames from an MCAP recording made by ``stembot record`` (``common.recording``).

Every ``camera/rgbd`` payload in the file (or those on ``topic``) is decoded into a ``Frame``
and handed on with its original capture time and metadata. A payload that does not decode is
skipped and counted (``bad``), never fatal.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional

from common.errors import DecodeError
from common.messages import Frame
from common.recording import RecordingError, read_mcap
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

    def _frames(self) -> Iterator[Frame]:
        while True:
            found = False
            try:
                for rec in read_mcap(self.path, self._keys()):
                    try:
                        frame = Frame.decode(rec.payload)
                    except DecodeError:
                        self.bad += 1
                        continue
                    found = True
                    yield frame
            except RecordingError as exc:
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
