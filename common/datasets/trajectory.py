"""Trajectories: the project's one TUM trajectory reader and writer (``t tx ty tz qx qy qz qw``,
camera in world, seconds, Hamilton quaternions: what evo and the TUM tools read), Open3D ``.log``
poses, and looking poses up by time. Stamps go through exact decimals, so nanoseconds survive a
round trip through a file."""

from __future__ import annotations

import decimal
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

from common.datasets.format import MAX_DT_S, DatasetError, data_lines
from common.se3 import matrix_to_quaternion, quaternion_to_matrix

TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"


class TrajectoryError(DatasetError):
    """A trajectory file is missing, empty or holds a line that is not 8 finite numbers."""


def seconds_to_ns(t: decimal.Decimal | float | str) -> int:
    return int(decimal.Decimal(str(t)) * 1_000_000_000)


def read_trajectory(path: str | Path) -> list[tuple[int, np.ndarray]]:
    """A TUM trajectory (``t tx ty tz qx qy qz qw`` lines) as sorted ``(stamp_ns, T_world_camera)``."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError(f"trajectory {str(path)!r} does not exist")
    out = []
    for n, line in data_lines(path):
        parts = line.replace(",", " ").split()
        try:
            if len(parts) != 8:
                raise ValueError(f"expected 8 numbers, got {len(parts)}")
            v = np.array([float(x) for x in parts[1:]])
            if not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-9:
                raise ValueError("non-finite value or zero quaternion")
            stamp = seconds_to_ns(parts[0])
        except (ValueError, decimal.InvalidOperation) as exc:
            raise TrajectoryError(f"{path}:{n}: {exc}") from None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_to_matrix(v[3:]), v[:3]
        out.append((stamp, T))
    if not out:
        raise TrajectoryError(f"{path} holds no poses")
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


def stamp_name(stamp_ns: int) -> str:
    """A frame's file name from its capture time: seconds with 6 decimals (TUM's, the exporter's)."""
    return f"{decimal.Decimal(int(stamp_ns)) / decimal.Decimal(10 ** 9):.6f}"


def tum_line(stamp_ns: int, T: np.ndarray) -> str:
    """One TUM trajectory line: ``t tx ty tz qx qy qz qw`` (camera in world, seconds)."""
    R = np.asarray(T, float)[:3, :3]
    t = np.asarray(T, float)[:3, 3]
    q = matrix_to_quaternion(R)
    sec = decimal.Decimal(int(stamp_ns)) / decimal.Decimal(10 ** 9)
    return (f"{sec:.9f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
            f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")


def write_trajectory(path: str | Path, poses: Iterable[tuple[int, np.ndarray]],
                     title: Optional[str] = None) -> int:
    """Write ``(stamp_ns, T_world_camera)`` pairs as a TUM trajectory; returns the pose count."""
    lines = ([f"# {title}"] if title else []) + [TUM_HEADER]
    n = 0
    for stamp_ns, T in poses:
        lines.append(tum_line(int(stamp_ns), np.asarray(T, float)))
        n += 1
    Path(path).write_text("\n".join(lines) + "\n")
    return n
