"""Offline RGB-D data: the one reader of data-set folders, the one reader of frames from an MCAP
recording, and the one writer of the folder format (``docs/datasets.md``).

Every offline tool reads its frames here: ``stembot segment``, ``stembot map build``, ``stembot
slam run`` (through ``services.slam.sources``), the bridge's replay cameras (``tum`` and
``mcap``) and the simulator's exporter (which writes through ``write_folder``). Frames come out as
``common.messages.Frame``, exactly what the live services receive on ``camera/rgbd``, so each
stage runs the same core code offline as live. This module does file I/O and nothing else; no
service's core imports it.

The folder format (the TUM RGB-D layout, extended):

- ``rgb.txt``, ``depth.txt``: ``timestamp path`` lines (seconds, ``#`` comments); the paths are
  relative to the folder (``rgb/<t>.png``, ``depth/<t>.png``). Each depth image is paired with the
  colour image nearest in time within 20 ms (TUM's ``associate.py``). ``rgb.txt`` is optional.
- depth PNGs: 16-bit, single channel, ``depth_scale`` units per metre (5000 when not given, as in
  TUM), 0 = no measurement.
- ``intrinsics.json``: ``fx fy cx cy width height depth_scale`` of the depth image (the colour
  image is registered to it), optionally ``depth_range_m`` ``[min, max]``, the sensor's valid depth. Flags (``intrinsics=``, ``depth_scale=``) override the file, which is
  how a folder without one is read; with neither, opening fails unless the caller accepts the
  PrimeSense default (fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480, scaled to the image).
- ``groundtruth.txt`` (optional): TUM trajectory ``t tx ty tz qx qy qz qw``, camera in world.
- ``labels/`` (optional): 8-bit PNGs named like the depth images (``labels/<t>.png``): 0 none,
  1 traversable stem, 2 obstacle leaf, 3 other. When the folder exists, every depth image needs
  one.
- ``confidence/`` (optional, written by ``stembot segment``): 16-bit PNGs, confidence x 65535.

The Open3D reconstruction layout (``depth/`` and ``image/`` or ``color/`` folders of numbered
files, depth in millimetres, optional ``trajectory.log``, no timestamps: frame i is at i / fps) is
read by the same reader, so the ICL-NUIM living-room cut in ``shared/datasets`` works unchanged.
"""

from __future__ import annotations

import bisect
import decimal
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Optional, Sequence

import numpy as np

from common.errors import DecodeError, StembotError
from common.messages import NO_LABEL, Frame, Intrinsics, Labels

TUM_DEPTH_SCALE = 5000.0      # TUM RGB-D: 1/5000 m per unit
OPEN3D_DEPTH_SCALE = 1000.0   # Open3D reconstruction layout (ICL-NUIM): millimetres
PRIMESENSE = (525.0, 525.0, 319.5, 239.5)  # fx, fy, cx, cy at 640x480 (TUM's and Open3D's default)
MAX_DT_S = 0.02               # depth <-> colour association window (TUM's associate.py)
CONFIDENCE_SCALE = 65535.0    # confidence/ PNGs: 16-bit, value / 65535
LABEL_NAMES = {0: "none", 1: "traversable", 2: "obstacle", 3: "other"}
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")


class DatasetError(StembotError):
    """A data-set folder or recording is missing files, holds unreadable or inconsistent ones, or
    lacks what the caller needs (intrinsics, poses, labels). The text names the file."""


# -- small file readers ---------------------------------------------------------------------------
def read_list(path: Path) -> list[tuple[decimal.Decimal, str]]:
    """``timestamp path`` lines, sorted; timestamps kept as exact decimals (ns without float error)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path} is missing")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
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


def seconds_to_ns(t: decimal.Decimal | float | str) -> int:
    return int(decimal.Decimal(str(t)) * 1_000_000_000)


def quaternion_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion ``(qx, qy, qz, qw)`` (normalised first)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_trajectory(path: str | Path) -> list[tuple[int, np.ndarray]]:
    """A TUM trajectory (``t tx ty tz qx qy qz qw`` lines) as sorted ``(stamp_ns, T_world_camera)``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"trajectory {str(path)!r} does not exist")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            if len(parts) != 8:
                raise ValueError(f"expected 8 numbers, got {len(parts)}")
            v = np.array([float(x) for x in parts[1:]])
            if not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-9:
                raise ValueError("non-finite value or zero quaternion")
            stamp = seconds_to_ns(parts[0])
        except (ValueError, decimal.InvalidOperation) as exc:
            raise DatasetError(f"{path}:{n}: {exc}") from None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_matrix(v[3:]), v[:3]
        out.append((stamp, T))
    if not out:
        raise DatasetError(f"{path} holds no poses")
    return sorted(out, key=lambda p: p[0])


def read_log(path: str | Path) -> list[np.ndarray]:
    """Poses of an Open3D ``.log`` trajectory (a metadata line, then 4 matrix rows, per frame)."""
    lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise DatasetError(f"{path}: line count {len(lines)} is not a multiple of 5")
    poses = []
    for i in range(0, len(lines), 5):
        try:
            T = np.array([[float(x) for x in row] for row in lines[i + 1:i + 5]])
            if T.shape != (4, 4):
                raise ValueError(f"pose {i // 5} is not 4x4")
        except ValueError as exc:
            raise DatasetError(f"{path}: {exc}") from None
        poses.append(T)
    return poses


class PoseMatcher:
    """Poses ``(stamp_ns, T)`` looked up by time: the nearest within ``max_dt`` seconds, or None."""

    def __init__(self, poses: Sequence[tuple[int, np.ndarray]], max_dt: float = MAX_DT_S) -> None:
        stamps = np.array([s for s, _ in poses], np.int64)
        order = np.argsort(stamps, kind="stable")
        self.stamps = stamps[order]
        self.poses = [np.asarray(poses[int(i)][1], np.float64) for i in order]
        self.max_dt_ns = int(max_dt * 1e9)

    def __call__(self, stamp_ns: int) -> Optional[np.ndarray]:
        i = int(np.searchsorted(self.stamps, stamp_ns))
        best, dist = None, self.max_dt_ns
        for j in (i - 1, i):
            if 0 <= j < len(self.stamps) and abs(int(self.stamps[j]) - int(stamp_ns)) <= dist:
                best, dist = j, abs(int(self.stamps[j]) - int(stamp_ns))
        return None if best is None else self.poses[best]


def match_poses(stamps_ns: Sequence[int], poses: Sequence[tuple[int, np.ndarray]],
                max_dt: float = MAX_DT_S) -> list[Optional[np.ndarray]]:
    """For each stamp, the pose nearest in time within ``max_dt`` seconds (None where there is none)."""
    find = PoseMatcher(poses, max_dt)
    return [find(s) for s in stamps_ns]


def _imread(path: Path, flags: int) -> Optional[np.ndarray]:
    import cv2

    return cv2.imread(str(path), flags)


def read_depth_png(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the depth image")
    if img.dtype != np.uint16 or img.ndim != 2:
        bits = img.dtype.itemsize * 8
        ch = 1 if img.ndim == 2 else img.shape[2]
        raise DatasetError(f"{path}: depth images must be 16-bit single-channel PNGs, this one is "
                           f"{bits}-bit with {ch} channel(s)")
    return img


def read_rgb_image(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the colour image")
    if img.dtype == np.uint8 and img.ndim == 2:  # a grey image: three equal channels
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        bits = img.dtype.itemsize * 8
        raise DatasetError(f"{path}: colour images must be 8-bit RGB, this one is {bits}-bit "
                           f"with shape {img.shape}")
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB


def read_label_png(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the label image")
    if img.dtype != np.uint8 or img.ndim != 2:
        bits = img.dtype.itemsize * 8
        raise DatasetError(f"{path}: label images must be 8-bit single-channel PNGs (0 none, "
                           f"1 traversable, 2 obstacle, 3 other), this one is {bits}-bit with shape {img.shape}")
    if int(img.max(initial=0)) > 3:
        raise DatasetError(f"{path}: label value {int(img.max())} is not 0 none, 1 traversable, 2 obstacle "
                           "or 3 other")
    return img


def read_confidence_png(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise DatasetError(f"{path}: confidence images must be 16-bit (or 8-bit) single-channel PNGs")
    scale = CONFIDENCE_SCALE if img.dtype == np.uint16 else 255.0
    return (img.astype(np.float32) / np.float32(scale)).astype(np.float32)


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


# -- MCAP recordings ------------------------------------------------------------------------------
FRAME_KEYS = ("stembot/*/camera/rgbd",)


def mcap_frames(path: str | Path, keys: Optional[Iterable[str]] = None, *,
                on_bad: Optional[Callable[[Exception], None]] = None,
                increasing: bool = True) -> Iterator[Frame]:
    """``camera/rgbd`` frames of a recording (``keys``: key expressions, default every robot's),
    in log order. A payload that does not decode is skipped (``on_bad`` is told); with
    ``increasing`` a frame not later than the one before is skipped too (a replay loop, a
    restarted camera), as the SLAM node would refuse it."""
    from common.recording import RecordingError, read_mcap

    last = None
    try:
        for rec in read_mcap(path, list(keys or FRAME_KEYS)):
            try:
                f = Frame.decode(rec.payload)
            except DecodeError as exc:
                if on_bad is not None:
                    on_bad(exc)
                continue
            if increasing and last is not None and f.stamp_ns <= last:
                continue
            last = f.stamp_ns
            yield f
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None


def mcap_truth(path: str | Path) -> Optional[list[tuple[int, np.ndarray]]]:
    """The simulator's ground-truth camera poses (``sim/truth``) in a recording, or None."""
    from common.messages import Pose
    from common.recording import RecordingError, read_mcap

    out = []
    try:
        for rec in read_mcap(path, ["stembot/*/sim/truth"]):
            try:
                p = Pose.decode(rec.payload)
            except DecodeError:
                continue
            out.append((int(p.stamp_ns), np.asarray(p.T_world_camera, float)))
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None
    return out or None


@dataclass
class McapRecording:
    """Frames of a recording for offline tools: counted once on open, read lazily after."""

    path: Path
    count: int
    ground_truth: Optional[list[tuple[int, np.ndarray]]]
    keys: Optional[list[str]] = None

    def __len__(self) -> int:
        return self.count

    def frames(self, with_rgb: bool = True) -> Iterator[Frame]:
        for f in mcap_frames(self.path, self.keys):
            if not with_rgb:
                f.rgb = None
            yield f


def open_mcap(path: str | Path, keys: Optional[Iterable[str]] = None) -> McapRecording:
    """Open a recording and count its frames; ``DatasetError`` when it has none."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"recording {str(p)!r} does not exist")
    n = sum(1 for _ in mcap_frames(p, keys))
    if n == 0:
        raise DatasetError(f"{p}: no decodable camera/rgbd frames")
    return McapRecording(p, n, mcap_truth(p), list(keys) if keys else None)


# -- one source spec for the offline commands -----------------------------------------------------
@dataclass
class Source:
    """What ``--source tum:DIR|mcap:FILE`` opened: named frames, optional labels and ground truth."""

    spec: str
    kind: str  # "tum" or "mcap"
    folder: Optional[DatasetFolder] = None
    recording: Optional[McapRecording] = None
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.folder) if self.folder is not None else len(self.recording)  # type: ignore[arg-type]

    @property
    def ground_truth(self) -> Optional[list[tuple[int, np.ndarray]]]:
        return (self.folder or self.recording).ground_truth  # type: ignore[union-attr]

    @property
    def has_labels(self) -> bool:
        return self.folder is not None and self.folder.has_labels

    def items(self, with_rgb: bool = True, every: int = 1, limit: Optional[int] = None,
              with_labels: bool = True) -> Iterator[tuple[str, Frame, Optional[np.ndarray]]]:
        """``(name, frame, labels)`` of every ``every``-th frame (at most ``limit``); labels are the
        folder's ``labels/`` image (None without, or unless ``with_labels``). Names are the depth
        images' (folders) or ``%.6f`` capture seconds (recordings), as label files are named."""
        every = max(1, every)
        n = 0
        if self.folder is not None:
            for i in range(0, len(self.folder), every):
                if limit is not None and n >= limit:
                    return
                yield (self.folder.entries[i].name, self.folder.frame(i, with_rgb),
                       self.folder.labels(i) if with_labels else None)
                n += 1
            return
        assert self.recording is not None
        for i, f in enumerate(self.recording.frames(with_rgb)):
            if i % every:
                continue
            if limit is not None and n >= limit:
                return
            yield stamp_name(f.stamp_ns), f, None
            n += 1


def stamp_name(stamp_ns: int) -> str:
    """A frame's file name from its capture time: seconds with 6 decimals (TUM's, the exporter's)."""
    return f"{decimal.Decimal(int(stamp_ns)) / decimal.Decimal(10 ** 9):.6f}"


def open_source(spec: str, intrinsics: Optional[Sequence[float]] = None,
                depth_scale: Optional[float] = None, default_intrinsics: bool = False) -> Source:
    """Open ``tum:DIR`` (a data-set folder) or ``mcap:FILE`` (a recording). ``DatasetError``."""
    kind, sep, arg = str(spec).partition(":")
    if not sep or not arg or kind not in ("tum", "mcap"):
        raise DatasetError(f"source {spec!r} must be tum:DIR (a data-set folder) or mcap:FILE (a recording)")
    if kind == "tum":
        folder = open_folder(arg, intrinsics, depth_scale, default_intrinsics=default_intrinsics)
        return Source(spec, kind, folder=folder,
                      info={"frames": len(folder), "layout": folder.layout, "intrinsics": folder.intrinsics_from})
    if intrinsics is not None or depth_scale is not None:
        raise DatasetError("--intrinsics and --depth-scale apply to folders; a recording's frames carry their own")
    rec = open_mcap(arg)
    return Source(spec, kind, recording=rec, info={"frames": len(rec)})


def source_arguments(p: Any) -> None:
    """The ``--source``, ``--intrinsics`` and ``--depth-scale`` flags of the offline commands."""
    p.add_argument("--source", required=True, metavar="tum:DIR|mcap:FILE",
                   help="a data-set folder (TUM layout + intrinsics.json, docs/datasets.md) or a recording")
    p.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                   help="camera intrinsics for a folder without intrinsics.json (override it otherwise)")
    p.add_argument("--depth-scale", type=float, metavar="UNITS_PER_M",
                   help="depth PNG units per metre (default: intrinsics.json's, else 5000 as TUM)")


def source_from_args(args: Any) -> Source:
    k = parse_intrinsics_arg(args.intrinsics) if getattr(args, "intrinsics", None) else None
    return open_source(args.source, k, getattr(args, "depth_scale", None))


# -- label folders ---------------------------------------------------------------------------------
#: class names of a ``Labels`` message built from ground-truth ids (index = id): ``trunk`` and
#: ``leaves`` are the names the mapper's default class map knows, "other" it ignores.
GT_CLASSES = ("none", "trunk", "leaves", "other")


def labels_from_ids(seq: int, stamp_ns: int, ids: np.ndarray, confidence: Optional[np.ndarray] = None,
                    backend: str = "labels") -> Labels:
    """A ``Labels`` message from a ground-truth id image (a ``labels/`` PNG): 0 becomes no label,
    confidence 1 unless given (a ``confidence/`` PNG)."""
    ids = np.asarray(ids, np.uint8)
    index = ids.copy()
    index[ids == 0] = NO_LABEL
    conf = np.ones(ids.shape, np.float32) if confidence is None else np.asarray(confidence, np.float32)
    conf = np.where(ids == 0, np.float32(0), conf).astype(np.float32)
    return Labels(seq=seq, stamp_ns=stamp_ns, classes=list(GT_CLASSES), index=index, confidence=conf,
                  backend=backend)


class LabelFolder:
    """A folder of label PNGs named like the frames (``labels/``, or a data-set folder holding one),
    with the ``confidence/`` folder beside it when there is one."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_dir():
            raise DatasetError(f"label folder {str(p)!r} does not exist")
        if (p / "labels").is_dir():
            p = p / "labels"
        self.path = p
        conf = p.parent / "confidence"
        self.confidence = conf if conf.is_dir() else None
        self.count = len(list(p.glob("*.png")))
        if self.count == 0:
            raise DatasetError(f"label folder {p} holds no PNG files")

    def check(self, names: Iterable[str]) -> None:
        """Every frame name must have a label image ("mismatched counts" otherwise)."""
        names = list(names)
        absent = [n for n in names if not (self.path / f"{n}.png").is_file()]
        if absent:
            raise DatasetError(f"{self.path} has {self.count} label PNGs for {len(names)} frames; {len(absent)} "
                               f"missing, first {absent[0]}.png (labels are named like the frames)")

    def ids(self, name: str, shape: tuple[int, int]) -> np.ndarray:
        f = self.path / f"{name}.png"
        if not f.is_file():
            raise DatasetError(f"{f} is missing (labels are named like the frames)")
        lab = read_label_png(f)
        if lab.shape != tuple(shape):
            raise DatasetError(f"{f} is {lab.shape[1]}x{lab.shape[0]}, its frame {shape[1]}x{shape[0]}")
        return lab

    def conf(self, name: str, shape: tuple[int, int]) -> Optional[np.ndarray]:
        if self.confidence is None or not (self.confidence / f"{name}.png").is_file():
            return None
        c = read_confidence_png(self.confidence / f"{name}.png")
        if c.shape != tuple(shape):
            raise DatasetError(f"{self.confidence / name}.png is {c.shape[1]}x{c.shape[0]}, its frame "
                               f"{shape[1]}x{shape[0]}")
        return c

    def labels(self, frame: Frame, name: str) -> Labels:
        shape = frame.depth.shape
        return labels_from_ids(frame.seq, frame.stamp_ns, self.ids(name, shape), self.conf(name, shape))



# -- the folder writer ----------------------------------------------------------------------------
class FolderWriter:
    """Writes a data-set folder frame by frame (the simulator's exporter and ``stembot segment``)."""

    def __init__(self, root: str | Path, depth_scale: float = TUM_DEPTH_SCALE) -> None:
        self.root = Path(root)
        self.depth_scale = float(depth_scale)
        self.rgb_lines = ["# color images", "# timestamp filename"]
        self.depth_lines = ["# depth maps", "# timestamp filename"]
        self.gt_lines: list[str] = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
        self.intrinsics: Optional[Intrinsics] = None
        self.count = 0
        self.poses = 0
        for d in ("rgb", "depth"):
            (self.root / d).mkdir(parents=True, exist_ok=True)

    def add(self, stamp_ns: int, depth: np.ndarray, depth_scale: float, intrinsics: Intrinsics,
            rgb: Optional[np.ndarray] = None, labels: Optional[np.ndarray] = None,
            T_world_camera: Optional[np.ndarray] = None) -> str:
        """Write one frame (depth converted to the folder's units); returns its name."""
        import cv2

        if self.intrinsics is None:
            self.intrinsics = intrinsics
        elif (intrinsics.width, intrinsics.height) != (self.intrinsics.width, self.intrinsics.height):
            raise DatasetError("all frames of a folder must have the same size")
        ts = stamp_name(stamp_ns)
        d = np.asarray(depth, np.float64) * (self.depth_scale / float(depth_scale))
        cv2.imwrite(str(self.root / "depth" / f"{ts}.png"), np.clip(np.rint(d), 0, 65535).astype(np.uint16))
        self.depth_lines.append(f"{ts} depth/{ts}.png")
        if rgb is not None:
            cv2.imwrite(str(self.root / "rgb" / f"{ts}.png"), np.ascontiguousarray(rgb[:, :, ::-1]))
            self.rgb_lines.append(f"{ts} rgb/{ts}.png")
        if labels is not None:
            write_labels(self.root / "labels", ts, labels)
        if T_world_camera is not None:
            self.gt_lines.append(tum_line(stamp_ns, np.asarray(T_world_camera, float)))
            self.poses += 1
        self.count += 1
        return ts

    def close(self) -> int:
        """Write the lists and ``intrinsics.json``; returns the number of frames."""
        (self.root / "rgb.txt").write_text("\n".join(self.rgb_lines) + "\n")
        (self.root / "depth.txt").write_text("\n".join(self.depth_lines) + "\n")
        if self.poses:
            (self.root / "groundtruth.txt").write_text("\n".join(self.gt_lines) + "\n")
        if self.intrinsics is not None:
            info = dict(self.intrinsics.as_dict(), depth_scale=self.depth_scale)
            (self.root / "intrinsics.json").write_text(json.dumps(info, indent=2) + "\n")
        return self.count


def write_labels(folder: Path, name: str, labels: np.ndarray,
                 confidence: Optional[np.ndarray] = None, confidence_folder: Optional[Path] = None) -> None:
    """``folder/<name>.png`` (8-bit ids 0-3) and, given, ``confidence_folder/<name>.png`` (16-bit)."""
    import cv2

    lab = np.asarray(labels)
    if lab.ndim != 2 or (lab.size and (lab.min() < 0 or lab.max() > 3)):
        raise DatasetError("labels must be an HxW image of ids 0 none, 1 traversable, 2 obstacle, 3 other")
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), lab.astype(np.uint8))
    if confidence is not None and confidence_folder is not None:
        confidence_folder.mkdir(parents=True, exist_ok=True)
        c = np.clip(np.nan_to_num(np.asarray(confidence, np.float64)), 0.0, 1.0) * CONFIDENCE_SCALE
        cv2.imwrite(str(confidence_folder / f"{name}.png"), np.rint(c).astype(np.uint16))


def tum_line(stamp_ns: int, T: np.ndarray) -> str:
    """One TUM trajectory line: ``t tx ty tz qx qy qz qw`` (camera in world, seconds)."""
    R = np.asarray(T, float)[:3, :3]
    t = np.asarray(T, float)[:3, 3]
    q = _matrix_quaternion(R)
    sec = decimal.Decimal(int(stamp_ns)) / decimal.Decimal(10 ** 9)
    return (f"{sec:.9f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
            f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")


def _matrix_quaternion(R: np.ndarray) -> np.ndarray:
    """(qx, qy, qz, qw), qw >= 0, of a rotation matrix (Shepperd's method)."""
    m = R
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q) / np.linalg.norm(q)
    return -q if q[3] < 0 else q


# -- progress ---------------------------------------------------------------------------------------
class Progress:
    """A counter line on stderr for long inputs: ``label 12/211 frames``, rewritten in place on a
    terminal, a line every tenth of the way otherwise (logs stay short)."""

    def __init__(self, label: str, total: Optional[int] = None, stream: Any = None) -> None:
        self.label, self.total, self.n = label, total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._every = max(1, (total or 10) // 10)

    def step(self, k: int = 1) -> None:
        self.n += k
        if self.tty:
            print(f"\r{self._text()}", end="", file=self.stream, flush=True)
        elif self.n % self._every == 0 or self.n == self.total:
            print(self._text(), file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)
        elif self.n % self._every and self.n != self.total:
            print(self._text(), file=self.stream, flush=True)

    def _text(self) -> str:
        return f"{self.label} {self.n}/{self.total} frames" if self.total else f"{self.label} {self.n} frames"
