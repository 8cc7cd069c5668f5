"""The folder reader: a TUM RGB-D layout (``rgb.txt``, ``depth.txt``, ``intrinsics.json``) or an
Open3D reconstruction layout, checked when opened and decoded lazily (``docs/datasets.md``)."""

from __future__ import annotations

import bisect
import decimal
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

from common.datasets.format import (INTRINSICS_KEYS, MAX_DT_S, OPEN3D_DEPTH_SCALE, PRIMESENSE, TUM_DEPTH_SCALE,
                                    DatasetError, data_lines)
from common.datasets.images import read_depth_png, read_label_png, read_rgb_image
from common.datasets.trajectory import read_log, read_trajectory, seconds_to_ns
from common.messages import Frame, Intrinsics


def read_list(path: Path) -> list[tuple[decimal.Decimal, str]]:
    """``timestamp path`` lines, sorted; timestamps kept as exact decimals (ns without float error)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path} is missing")
    out = []
    for n, line in data_lines(path):
        parts = line.split()
        try:
            if len(parts) < 2:
                raise IndexError
            out.append((decimal.Decimal(parts[0]), parts[1]))
        except (IndexError, decimal.InvalidOperation):
            raise DatasetError(f"{path}:{n}: expected 'timestamp path', got {line!r}") from None
    return sorted(out)


def associate(depth: list, rgb: list, max_dt: float = MAX_DT_S) -> list[tuple]:
    """Each ``(t, depth)`` entry with the ``rgb`` entry nearest in time within ``max_dt`` (or None)."""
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


# -- intrinsics -------------------------------------------------------------------------------------
def parse_intrinsics_arg(text: str) -> tuple[float, ...]:
    """``FX,FY,CX,CY`` (a command-line flag) as four floats; ``DatasetError`` otherwise."""
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise DatasetError(f"intrinsics {text!r} must be FX,FY,CX,CY (focal lengths > 0), "
                           "e.g. 525,525,319.5,239.5")
    return vals


def _intrinsics_file(root: Path) -> Optional[dict]:
    f = root / "intrinsics.json"
    if not f.is_file():
        return None
    try:
        d = json.loads(f.read_text())
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in d]
        if missing:
            raise ValueError(f"missing {', '.join(missing)} (needs {', '.join(INTRINSICS_KEYS)})")
        out = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
        for k in ("width", "height"):
            if k in d:
                out[k] = int(d[k])
        if "depth_scale" in d:
            out["depth_scale"] = float(d["depth_scale"])
            if not out["depth_scale"] > 0:
                raise ValueError("depth_scale must be > 0")
        if not (out["fx"] > 0 and out["fy"] > 0):
            raise ValueError("fx and fy must be > 0")
        if "depth_range_m" in d:  # the sensor's valid depth [min, max], metres (SLAM picks its preset by it)
            r = d["depth_range_m"]
            if not (isinstance(r, (list, tuple)) and len(r) == 2):
                raise ValueError("depth_range_m must be [min, max] in metres")
            lo, hi = float(r[0]), float(r[1])
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
                raise ValueError(f"depth_range_m {lo:g}-{hi:g} needs 0 <= min < max")
            out["depth_range_m"] = (lo, hi)
        return out
    except (OSError, ValueError, TypeError) as exc:
        raise DatasetError(f"{f}: bad intrinsics ({exc})") from None


# -- the folder reader ----------------------------------------------------------------------------
@dataclass(frozen=True)


class FrameEntry:
    """One frame of a folder: its name (the depth image's, without extension), time and files."""

    name: str
    stamp_ns: int
    depth: Path
    rgb: Optional[Path]
    labels: Optional[Path]


@dataclass


class DatasetFolder:
    """A data-set folder, checked when opened; images are decoded lazily, one frame at a time."""

    root: Path
    layout: str  # "tum" or "open3d"
    intrinsics: Intrinsics
    intrinsics_from: str  # "flags", "intrinsics.json" or "default"
    depth_scale: float
    entries: list[FrameEntry]
    ground_truth: Optional[list[tuple[int, np.ndarray]]]  # (stamp_ns, T_world_camera)
    has_labels: bool = False
    depth_scale_from: str = "default"  # "flags", "intrinsics.json" or "default"
    depth_range_m: Optional[tuple[float, float]] = None  # intrinsics.json's depth_range_m, if given

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.entries]

    @property
    def stamps_ns(self) -> list[int]:
        return [e.stamp_ns for e in self.entries]

    @property
    def depth_files(self) -> list[Path]:
        return [e.depth for e in self.entries]

    @property
    def rgb_files(self) -> list[Optional[Path]]:
        return [e.rgb for e in self.entries]

    @property
    def intrinsics_fxfycxcy(self) -> tuple[float, float, float, float]:
        k = self.intrinsics
        return (k.fx, k.fy, k.cx, k.cy)

    def frame(self, i: int, with_rgb: bool = True) -> Frame:
        """Frame ``i`` (seq ``i``) as the camera would publish it."""
        e = self.entries[i]
        depth = read_depth_png(e.depth)
        w, h = self.intrinsics.width, self.intrinsics.height
        if depth.shape != (h, w):
            raise DatasetError(f"{e.depth} is {depth.shape[1]}x{depth.shape[0]}, the folder's images are {w}x{h}")
        rgb = None
        if with_rgb and e.rgb is not None:
            rgb = read_rgb_image(e.rgb)
            if rgb.shape[:2] != depth.shape:
                raise DatasetError(f"{e.rgb} is {rgb.shape[1]}x{rgb.shape[0]}, its depth image {w}x{h}")
        return Frame(seq=i, stamp_ns=e.stamp_ns, intrinsics=self.intrinsics, depth_scale=self.depth_scale,
                     depth=depth, rgb=rgb, source=f"dataset:{self.root.name}")

    def frames(self, start: int = 0, stop: Optional[int] = None, step: int = 1,
               with_rgb: bool = False) -> Iterator[Frame]:
        """Frames ``start:stop:step``, decoded lazily (one image in memory at a time)."""
        for i in range(start, len(self) if stop is None else min(stop, len(self)), max(1, step)):
            yield self.frame(i, with_rgb)

    def labels(self, i: int) -> Optional[np.ndarray]:
        """The ``labels/`` image of frame ``i`` (uint8 ground-truth ids), None without labels."""
        e = self.entries[i]
        if e.labels is None:
            return None
        lab = read_label_png(e.labels)
        if lab.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DatasetError(f"{e.labels} is {lab.shape[1]}x{lab.shape[0]}, the depth images "
                               f"{self.intrinsics.width}x{self.intrinsics.height}")
        return lab


def open_folder(root: str | Path, intrinsics: Optional[Sequence[float]] = None,
                depth_scale: Optional[float] = None, *, default_intrinsics: bool = False,
                fps: float = 30.0, max_dt: float = MAX_DT_S) -> DatasetFolder:
    """Open and check a data-set folder (module docstring). ``intrinsics`` (fx, fy, cx, cy) and
    ``depth_scale`` override ``intrinsics.json``; ``default_intrinsics`` accepts the PrimeSense
    default for a folder with neither. Raises ``DatasetError`` naming what is wrong."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"data-set folder {str(root)!r} does not exist")
    if (root / "depth.txt").is_file():
        layout = "tum"
        rgb = read_list(root / "rgb.txt") if (root / "rgb.txt").is_file() else []
        pairs = associate(read_list(root / "depth.txt"), rgb, max_dt)
        if not pairs:
            raise DatasetError(f"{root / 'depth.txt'} lists no images")
        raw = [(seconds_to_ns(t), root / d, root / r if r else None) for t, d, r in pairs]
        scale_default = TUM_DEPTH_SCALE
    elif (root / "depth").is_dir():
        layout = "open3d"
        depth_files = sorted((root / "depth").glob("*.png"))
        if not depth_files:
            raise DatasetError(f"{root / 'depth'} holds no PNG files")
        colour = root / "image" if (root / "image").is_dir() else root / "color"
        raw = []
        for i, f in enumerate(depth_files):
            c = next((c for c in (colour / (f.stem + ext) for ext in (".jpg", ".png")) if c.is_file()), None)
            raw.append((int(round(i * 1e9 / fps)), f, c))
        scale_default = OPEN3D_DEPTH_SCALE
    else:
        raise DatasetError(f"{root} has neither depth.txt (TUM layout) nor a depth/ folder (Open3D layout)")

    missing = [p for _, d, r in raw for p in (d, r) if p is not None and not p.is_file()]
    if missing:
        raise DatasetError(f"{root}: {len(missing)} listed image(s) missing, first {missing[0]}")

    label_dir = root / "labels"
    has_labels = label_dir.is_dir()
    entries = []
    for stamp, d, r in raw:
        lab = label_dir / (d.stem + ".png") if has_labels else None
        entries.append(FrameEntry(d.stem, stamp, d, r, lab))
    if has_labels:
        absent = [e.labels for e in entries if not e.labels.is_file()]
        if absent:
            n_png = len(list(label_dir.glob("*.png")))
            raise DatasetError(f"{label_dir} has {n_png} PNGs for {len(entries)} depth images; "
                               f"{len(absent)} missing, first {absent[0].name} (labels are named like the depth images)")

    first = read_depth_png(entries[0].depth)
    h, w = first.shape
    meta = _intrinsics_file(root)
    if intrinsics is not None:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        source = "flags"
    elif meta is not None:
        fx, fy, cx, cy = meta["fx"], meta["fy"], meta["cx"], meta["cy"]
        source = "intrinsics.json"
        if (meta.get("width", w), meta.get("height", h)) != (w, h):
            raise DatasetError(f"{root / 'intrinsics.json'} says {meta.get('width')}x{meta.get('height')}, "
                               f"the depth images are {w}x{h}")
    elif default_intrinsics:
        s = w / 640.0
        fx, fy, cx, cy = (v * s for v in PRIMESENSE)
        source = "default"
    else:
        raise DatasetError(f"{root}: unknown intrinsics: no intrinsics.json (fx fy cx cy width height "
                           "depth_scale) and no --intrinsics FX,FY,CX,CY given (TUM/PrimeSense at 640x480: "
                           "525,525,319.5,239.5)")
    scale = float(depth_scale) if depth_scale else (meta or {}).get("depth_scale", scale_default)
    scale_from = "flags" if depth_scale else ("intrinsics.json" if "depth_scale" in (meta or {}) else "default")
    if not scale > 0:
        raise DatasetError(f"depth_scale {scale} must be > 0 (depth units per metre)")
    try:
        k = Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=w, height=h)
    except ValueError as exc:
        raise DatasetError(f"{root}: bad intrinsics ({exc})") from None

    gt = None
    if layout == "tum" and (root / "groundtruth.txt").is_file():
        gt = read_trajectory(root / "groundtruth.txt")
    elif layout == "open3d" and (root / "trajectory.log").is_file():
        poses = read_log(root / "trajectory.log")
        if len(poses) != len(entries):
            raise DatasetError(f"{root / 'trajectory.log'} has {len(poses)} poses for {len(entries)} frames")
        gt = [(e.stamp_ns, T) for e, T in zip(entries, poses)]
    return DatasetFolder(root, layout, k, source, scale, entries, gt, has_labels, scale_from,
                         (meta or {}).get("depth_range_m"))
