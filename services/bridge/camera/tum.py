"""A data-set folder replayed as a camera, so public RGB-D data sets run through the real stack.

The folder is read by ``common.datasets`` (the project's one reader of the format,
``docs/datasets.md``): ``rgb.txt`` and ``depth.txt`` (lines ``timestamp path``, ``#`` comments),
the images they name, and optionally ``intrinsics.json`` (``{"fx", "fy", "cx", "cy", "width",
"height", "depth_scale"}``); Open3D's reconstruction layout works too. Depth PNGs are 16-bit,
``depth_scale`` units per metre (the file's, else this source's ``depth_scale``, 5000 as TUM).
Each depth image is paired with the RGB image nearest in time within ``max_dt`` (TUM's
``associate.py`` uses 0.02 s). Frames carry the data set's own timestamps, so poses stay
comparable with its ``groundtruth.txt``. Without ``intrinsics.json`` the TUM default camera
(fx = fy = 525, cx = 319.5, cy = 239.5) is assumed, scaled to the image size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from common.datasets import DatasetError, DatasetFolder, associate, open_folder, read_list  # noqa: F401
from common.messages import Intrinsics
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource, default_T_body_camera


class TumFolder(CameraSource):
    name = "tum"
    live = False

    def __init__(self, path: str | Path, depth_scale: float = 5000.0, loop: bool = True, max_dt: float = 0.02,
                 T_body_camera: Optional[np.ndarray] = None):
        super().__init__()
        self.root = Path(path)
        self.depth_scale, self.loop, self.max_dt = depth_scale, loop, max_dt
        self.T_body_camera = default_T_body_camera() if T_body_camera is None else T_body_camera
        self.folder: Optional[DatasetFolder] = None
        self.intrinsics: Optional[Intrinsics] = None
        self._i = 0

    def _do_open(self) -> None:
        try:
            self.folder = open_folder(self.root, default_intrinsics=True, max_dt=self.max_dt)
        except DatasetError as exc:
            raise CameraError(f"TUM folder: {exc}") from None
        if self.folder.depth_scale_from == "default" and self.folder.layout == "tum":
            self.folder.depth_scale = float(self.depth_scale)
        self.depth_scale = self.folder.depth_scale
        self.intrinsics = self.folder.intrinsics
        self._i = 0

    @property
    def pairs(self) -> list[tuple]:
        """``(stamp_ns, depth file, rgb file or None)`` per frame."""
        return [] if self.folder is None else [(e.stamp_ns, e.depth, e.rgb) for e in self.folder.entries]

    def __len__(self) -> int:
        return 0 if self.folder is None else len(self.folder)

    def _do_read(self, timeout: float) -> Optional[CameraFrame]:
        assert self.folder is not None
        if self._i >= len(self.folder):
            if not self.loop:
                return None
            self._i = 0
        i = self._i
        self._i += 1
        try:
            f = self.folder.frame(i, with_rgb=True)
        except DatasetError as exc:
            raise CameraError(str(exc)) from None
        return CameraFrame(f.stamp_ns, f.intrinsics, f.depth_scale, f.depth, f.rgb, self.T_body_camera.copy())
