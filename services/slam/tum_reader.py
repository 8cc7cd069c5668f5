"""Read RGB-D sequences from folders: the TUM RGB-D layout and Open3D's reconstruction layout.

- TUM RGB-D: ``rgb.txt`` and ``depth.txt`` (``timestamp path`` lines, ``#`` comments), depth PNG in
  1/5000 m, optional ``groundtruth.txt`` (TUM trajectory). RGB is matched to each depth image by
  nearest timestamp (within 20 ms, as TUM's ``associate.py``); a depth image without one gets none.
- Open3D reconstruction layout (the ICL-NUIM living room cut in ``shared/datasets``): ``depth/``
  and ``image/`` (or ``color/``) folders of numbered files, depth PNG in millimetres, optional
  ``trajectory.log`` (per frame a line of three integers, then the 4x4 camera-to-world matrix).
  There are no timestamps: frame ``i`` is stamped ``i / fps`` (30 Hz by default).

Intrinsics are not stored in either layout: pass them, or take ``TUM_FR1``-style defaults; a
``intrinsics.json`` (``{"fx":..,"fy":..,"cx":..,"cy":..}``) in the folder overrides the default.
This module does file I/O; it is used by the offline tools and tests, never by the node.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from services.slam.backend import DepthFrame, Intrinsics, SlamError

PRIMESENSE_DEFAULT = (525.0, 525.0, 319.5, 239.5)  # fx, fy, cx, cy for 640x480 (Open3D's default)


class DatasetError(SlamError):
    """A sequence folder is missing files or holds unreadable ones."""


@dataclass(frozen=True)
class Sequence:
    """An RGB-D sequence on disk: frame files, their stamps, and optional ground truth."""

    root: Path
    depth_files: list[Path]
    rgb_files: list[Path | None]
    stamps_ns: list[int]
    depth_scale: float
    intrinsics_fxfycxcy: tuple[float, float, float, float]
    ground_truth: list[tuple[int, np.ndarray]] | None  # (stamp_ns, T_world_camera)

    def __len__(self) -> int:
        return len(self.depth_files)

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1,
               with_rgb: bool = False) -> Iterator[DepthFrame]:
        """Decode frames ``start:stop:step`` lazily (one image in memory at a time)."""
        fx, fy, cx, cy = self.intrinsics_fxfycxcy
        for i in range(start, len(self) if stop is None else min(stop, len(self)), step):
            depth = cv2.imread(str(self.depth_files[i]), cv2.IMREAD_UNCHANGED)
            if depth is None or depth.dtype != np.uint16 or depth.ndim != 2:
                raise DatasetError(f"{self.depth_files[i]} is not a 16-bit single-channel PNG")
            rgb = None
            if with_rgb and self.rgb_files[i] is not None:
                bgr = cv2.imread(str(self.rgb_files[i]), cv2.IMREAD_COLOR)
                rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            h, w = depth.shape
            yield DepthFrame(i, self.stamps_ns[i], Intrinsics(fx, fy, cx, cy, w, h),
                             self.depth_scale, depth, rgb)


def open_sequence(root: str | Path, intrinsics: tuple[float, float, float, float] | None = None,
                  fps: float = 30.0) -> Sequence:
    """Open a TUM or Open3D-layout folder (see the module docstring). Raises ``DatasetError``."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"sequence folder {root} does not exist")
    k = intrinsics or _intrinsics_file(root) or PRIMESENSE_DEFAULT
    if (root / "depth.txt").is_file():
        return _open_tum(root, k)
    if (root / "depth").is_dir():
        return _open_folders(root, k, fps)
    raise DatasetError(f"{root} has neither depth.txt (TUM) nor a depth/ folder (Open3D layout)")


def _intrinsics_file(root: Path) -> tuple[float, float, float, float] | None:
    f = root / "intrinsics.json"
    if not f.is_file():
        return None
    try:
        d = json.loads(f.read_text())
        return float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{f}: {exc}") from exc


def _read_list(path: Path) -> list[tuple[float, str]]:
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            raise DatasetError(f"{path}: bad line {line!r}")
        out.append((float(parts[0]), parts[1]))
    return out


def _open_tum(root: Path, k: tuple[float, float, float, float]) -> Sequence:
    depth = _read_list(root / "depth.txt")
    rgb = _read_list(root / "rgb.txt") if (root / "rgb.txt").is_file() else []
    rgb_t = np.array([t for t, _ in rgb])
    rgb_files: list[Path | None] = []
    for t, _ in depth:
        if len(rgb_t):
            j = int(np.argmin(np.abs(rgb_t - t)))
            rgb_files.append(root / rgb[j][1] if abs(rgb_t[j] - t) < 0.02 else None)
        else:
            rgb_files.append(None)
    gt = None
    if (root / "groundtruth.txt").is_file():
        from services.slam.trajectory_io import read_tum

        gt = read_tum(root / "groundtruth.txt")
    return Sequence(root, [root / p for _, p in depth], rgb_files,
                    [int(round(t * 1e9)) for t, _ in depth], 5000.0, k, gt)


def _open_folders(root: Path, k: tuple[float, float, float, float], fps: float) -> Sequence:
    depth_files = sorted((root / "depth").glob("*.png"))
    if not depth_files:
        raise DatasetError(f"{root / 'depth'} holds no PNG files")
    colour_dir = root / "image" if (root / "image").is_dir() else root / "color"
    rgb_files: list[Path | None] = []
    for f in depth_files:
        cands = [colour_dir / (f.stem + ext) for ext in (".jpg", ".png")]
        rgb_files.append(next((c for c in cands if c.is_file()), None))
    stamps = [int(round(i * 1e9 / fps)) for i in range(len(depth_files))]
    gt = None
    if (root / "trajectory.log").is_file():
        poses = read_log(root / "trajectory.log")
        if len(poses) != len(depth_files):
            raise DatasetError(f"trajectory.log has {len(poses)} poses for {len(depth_files)} frames")
        gt = list(zip(stamps, poses))
    return Sequence(root, depth_files, rgb_files, stamps, 1000.0, k, gt)


def read_log(path: Path) -> list[np.ndarray]:
    """Poses of an Open3D ``.log`` trajectory (metadata line, then 4 matrix rows, per frame)."""
    lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise DatasetError(f"{path}: line count {len(lines)} is not a multiple of 5")
    poses = []
    for i in range(0, len(lines), 5):
        try:
            poses.append(np.array([[float(x) for x in row] for row in lines[i + 1:i + 5]]))
        except ValueError as exc:
            raise DatasetError(f"{path}: {exc}") from exc
    return poses
