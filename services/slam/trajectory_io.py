"""TUM trajectory files: ``timestamp tx ty tz qx qy qz qw`` per line, seconds, Hamilton quaternions.

This is the format evo, the TUM RGB-D tools and most SLAM evaluations read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from services.slam.backend import SlamError


class TrajectoryFileError(SlamError):
    """A trajectory file cannot be parsed."""


def format_tum(stamp_ns: int, T: np.ndarray) -> str:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
    t = T[:3, 3]
    return (f"{stamp_ns * 1e-9:.9f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
            f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")


def write_tum(path: str | Path, poses: Iterable[tuple[int, np.ndarray]]) -> int:
    """Write ``(stamp_ns, T_world_camera)`` pairs; return the number of lines."""
    lines = [format_tum(s, T) for s, T in poses]
    Path(path).write_text("\n".join(lines) + ("\n" if lines else ""))
    return len(lines)


def read_tum(path: str | Path) -> list[tuple[int, np.ndarray]]:
    """Read a TUM trajectory as ``(stamp_ns, T)`` pairs, sorted by time. Raises ``TrajectoryFileError``."""
    out = []
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise TrajectoryFileError(f"cannot read {path}: {exc}") from exc
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise TrajectoryFileError(f"{path}:{n}: expected 8 numbers, got {len(parts)}")
        try:
            v = [float(x) for x in parts]
        except ValueError as exc:
            raise TrajectoryFileError(f"{path}:{n}: {exc}") from exc
        q = np.array(v[4:8])
        if not np.isfinite(v).all() or np.linalg.norm(q) < 1e-9:
            raise TrajectoryFileError(f"{path}:{n}: non-finite value or zero quaternion")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
        T[:3, 3] = v[1:4]
        out.append((int(round(v[0] * 1e9)), T))
    out.sort(key=lambda p: p[0])
    return out
