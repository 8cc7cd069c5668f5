"""SLAM's resume files: the latest trusted pose (JSON) and the tracking window's world-frame
points (``<file>.map.npz``), written atomically (``common.durable.write_atomic``) and read back
with every failure turned into one warning and a fresh start. Kept apart from the node so the
node only translates messages; no bus here, file I/O only."""

from __future__ import annotations

import json
import logging
import os
import time
from typing import Callable

import numpy as np

from common.durable import write_atomic
from common.messages import rigid_error

__all__ = ["ResumeWriter", "load_resume_map", "load_resume_pose", "save_resume_map", "save_resume_pose"]


def save_resume_pose(path: str, T: np.ndarray, stamp_ns: int) -> None:
    """The latest pose, as JSON (atomic: a crash mid-write leaves the previous pose)."""
    doc = {"stamp_ns": int(stamp_ns), "T_world_camera": np.asarray(T, float).ravel().tolist()}
    write_atomic(path, lambda fh: fh.write(json.dumps(doc).encode()))


def save_resume_map(path: str, points: np.ndarray) -> None:
    """The tracking window's world-frame points, next to the resume pose (atomic like it)."""
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    write_atomic(f"{path}.map.npz", lambda fh: np.savez(fh, points=pts))


def load_resume_map(path: str) -> np.ndarray | None:
    """The points saved by ``save_resume_map``, or None (absent, or unreadable in any way: one
    warning). A torn or empty archive raises whatever zipfile or numpy meet first (BadZipFile,
    EOFError, ...): any failure here means a fresh start, never a crash."""
    name = f"{path}.map.npz"
    if not path or not os.path.isfile(name):
        return None
    try:
        with np.load(name, allow_pickle=False) as data:
            pts = np.asarray(data["points"], float).reshape(-1, 3)
        if not np.isfinite(pts).all():
            raise ValueError("non-finite points")
    except Exception as exc:
        logging.getLogger("slam").warning("ignoring resume map %s (%s: %s); starting a new map", name,
                                          type(exc).__name__, exc)
        return None
    return pts


def load_resume_pose(path: str) -> tuple[float, ...] | None:
    """The pose saved by a previous run of the service, or None (absent, or unreadable, torn,
    empty or not a rigid transform: one warning, and a fresh start)."""
    if not path or not os.path.isfile(path):
        return None
    try:
        with open(path, "rb") as fh:
            T = [float(v) for v in json.loads(fh.read())["T_world_camera"]]
        if len(T) != 16 or not np.isfinite(T).all():
            raise ValueError("not 16 finite numbers")
        bad = rigid_error(np.array(T).reshape(4, 4))
        if bad:
            raise ValueError(f"not a rigid transform: {bad}")
    except Exception as exc:
        logging.getLogger("slam").warning("ignoring resume file %s (%s: %s); starting fresh", path,
                                          type(exc).__name__, exc)
        return None
    return tuple(T)


class ResumeWriter:
    """When the resume files are written: the pose at most every ``pose_period_s`` (a trusted
    frame), the map at every keyframe or loop closure and until one write got through. A failed
    write raises (the caller logs and counts it); the next trusted frame tries again."""

    def __init__(self, path: str, pose_period_s: float = 0.1) -> None:
        self.path = path
        self.pose_period_s = pose_period_s
        self._saved_t = float("-inf")
        self._map_saved = False

    def save(self, T_world_camera: np.ndarray, stamp_ns: int, *, new_map: bool,
             local_map: Callable[[], np.ndarray | None]) -> None:
        """After a trusted frame: its pose; and ``local_map()``'s points when ``new_map`` (a
        keyframe or a loop) or the last map write failed. Raises ``OSError``/``ValueError``."""
        now = time.monotonic()
        if now - self._saved_t > self.pose_period_s:
            self._saved_t = now
            save_resume_pose(self.path, T_world_camera, stamp_ns)
        if new_map or not self._map_saved:
            points = local_map()
            if points is not None:
                self._map_saved = False  # until this write is through
                save_resume_map(self.path, points)
                self._map_saved = True
