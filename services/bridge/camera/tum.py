"""A folder in the TUM RGB-D layout, so public RGB-D data sets replay through the real stack.

Layout: ``rgb.txt`` and ``depth.txt`` (lines ``timestamp path``, ``#`` comments), the images they
name, and optionally ``intrinsics.json`` (``{"fx", "fy", "cx", "cy", "width", "height",
"depth_scale"}``). Depth PNGs are 16-bit, 5000 units per metre unless ``depth_scale`` says
otherwise. Each depth image is paired with the RGB image nearest in time within ``max_dt``
(TUM's ``associate.py`` uses 0.02 s). Frames carry the data set's own timestamps, so poses stay
comparable with its ``groundtruth.txt``. Without ``intrinsics.json`` the TUM default camera
(fx = fy = 525, cx = 319.5, cy = 239.5) is assumed, scaled to the image size.
"""

from __future__ import annotations

import bisect
import decimal
import json
from pathlib import Path
from typing import Optional

import numpy as np

from common.messages import Intrinsics
from services.bridge.camera.base import CameraError, CameraFrame, CameraSource, default_T_body_camera


def read_list(path: Path) -> list[tuple[decimal.Decimal, str]]:
    """``timestamp path`` lines; timestamps kept as exact decimals (ns stamps without float error)."""
    if not path.is_file():
        raise CameraError(f"TUM folder: {path} is missing")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((decimal.Decimal(parts[0]), parts[1]))
        except (ValueError, IndexError, decimal.InvalidOperation):
            raise CameraError(f"{path}:{n}: expected 'timestamp path', got {line!r}") from None
    return sorted(out)


def associate(depth: list, rgb: list, max_dt: float) -> list[tuple]:
    """Each depth entry with the nearest RGB entry within ``max_dt`` (None when there is none)."""
    times = [t for t, _ in rgb]
    out = []
    for t, d in depth:
        i = bisect.bisect_left(times, t)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(times) and abs(float(times[j] - t)) <= max_dt and (
                    best is None or abs(times[j] - t) < abs(times[best] - t)):
                best = j
        out.append((t, d, rgb[best][1] if best is not None else None))
    return out


class TumFolder(CameraSource):
    name = "tum"
    live = False

    def __init__(self, path: str | Path, depth_scale: float = 5000.0, loop: bool = True, max_dt: float = 0.02,
                 T_body_camera: Optional[np.ndarray] = None):
        super().__init__()
        self.root = Path(path)
        self.depth_scale, self.loop, self.max_dt = depth_scale, loop, max_dt
        self.T_body_camera = default_T_body_camera() if T_body_camera is None else T_body_camera
        self.pairs: list[tuple] = []
        self.intrinsics: Optional[Intrinsics] = None
        self._i = 0

    def _do_open(self) -> None:
        if not self.root.is_dir():
            raise CameraError(f"TUM folder {str(self.root)!r} does not exist")
        rgb = read_list(self.root / "rgb.txt") if (self.root / "rgb.txt").is_file() else []
        self.pairs = associate(read_list(self.root / "depth.txt"), rgb, self.max_dt)
        if not self.pairs:
            raise CameraError(f"TUM folder {self.root}: depth.txt lists no images")
        meta = self.root / "intrinsics.json"
        first = self._load_depth(self.pairs[0][1])
        h, w = first.shape
        if meta.is_file():
            try:
                k = json.loads(meta.read_text())
                self.depth_scale = float(k.get("depth_scale", self.depth_scale))
                self.intrinsics = Intrinsics(fx=float(k["fx"]), fy=float(k["fy"]), cx=float(k["cx"]), cy=float(k["cy"]),
                                             width=int(k.get("width", w)), height=int(k.get("height", h)))
            except (ValueError, KeyError, TypeError) as exc:
                raise CameraError(f"{meta}: bad intrinsics ({exc})") from None
        else:
            s = w / 640.0
            self.intrinsics = Intrinsics(fx=525.0 * s, fy=525.0 * s, cx=319.5 * s, cy=239.5 * s, width=w, height=h)
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise CameraError(f"{self.root}: images are {w}x{h}, intrinsics say "
                              f"{self.intrinsics.width}x{self.intrinsics.height}")
        self._i = 0

    def _load_depth(self, rel: str) -> np.ndarray:
        import cv2

        img = cv2.imread(str(self.root / rel), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise CameraError(f"{self.root / rel}: not a 16-bit single-channel depth PNG")
        return img

    def _load_rgb(self, rel: str) -> np.ndarray:
        import cv2

        img = cv2.imread(str(self.root / rel), cv2.IMREAD_COLOR)
        if img is None:
            raise CameraError(f"{self.root / rel}: cannot read the colour image")
        return np.ascontiguousarray(img[:, :, ::-1])

    def __len__(self) -> int:
        return len(self.pairs)

    def _do_read(self, timeout: float) -> Optional[CameraFrame]:
        if self._i >= len(self.pairs):
            if not self.loop:
                return None
            self._i = 0
        t, d, r = self.pairs[self._i]
        self._i += 1
        depth = self._load_depth(d)
        rgb = self._load_rgb(r) if r else None
        if rgb is not None and rgb.shape[:2] != depth.shape:
            raise CameraError(f"{self.root}: {r} is {rgb.shape[:2]}, its depth {d} is {depth.shape}")
        assert self.intrinsics is not None
        return CameraFrame(int(t * 1_000_000_000), self.intrinsics, self.depth_scale, depth, rgb, self.T_body_camera.copy())
