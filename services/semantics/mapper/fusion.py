"""Matching frames, poses and labels by frame seq, and keeping observations for re-integration.

A frame is fused once its pose (``slam/pose``) and its labels (``semantics/labels``) are both
there; they arrive on three streams at different rates and latencies (frames at 30 Hz, poses a
few tens of ms later, labels at ~1 Hz in the paper), so each waits in a bounded buffer keyed by
seq. Every valid depth pixel clears free space; only pixels with a confident label of a class
that the configuration maps to a map class add a class hit.

Fused observations (depth, map classes, intrinsics, pose) are kept in a bounded store, so that
after a loop closure (``slam/trajectory``) the map can be rebuilt under the corrected poses.
No bus, no I/O.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.messages import NO_LABEL
from services.semantics.mapper.config import FusionConfig
from services.semantics.mapper.preprocess import DepthPreprocessor
from services.semantics.mapper.rays import Scan


@dataclass
class Observation:
    """One fused frame: what re-integration needs and nothing more (no RGB)."""

    seq: int
    stamp_ns: int
    depth: np.ndarray  # uint16 HxW, units of 1/depth_scale m
    depth_scale: float
    fx: float
    fy: float
    cx: float
    cy: float
    classes: np.ndarray  # int8 HxW map class, -1 none
    T_world_camera: np.ndarray
    pose_epoch: int = 0  # the SLAM trajectory epoch the pose was tracked in
    sigma_per_m2: float = 0.0  # depth noise sigma_z = this * z^2 when fused (0: hits are certain)
    views: np.ndarray | None = None  # uint8 HxW measurements each depth averages (None: one each)

    def scan(self, T_world_camera: np.ndarray | None = None) -> Scan:
        T = self.T_world_camera if T_world_camera is None else T_world_camera
        depth = self.depth.astype(np.float32) / np.float32(self.depth_scale)
        return Scan(depth, self.fx, self.fy, self.cx, self.cy, T, self.classes, self.seq, self.sigma_per_m2,
                    self.views)

    @property
    def nbytes(self) -> int:
        return int(self.depth.nbytes + self.classes.nbytes + (0 if self.views is None else self.views.nbytes))


class BoundedBySeq:
    """A dict seq -> item that forgets its oldest insertions beyond ``size``."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._d: OrderedDict[int, Any] = OrderedDict()
        self.evicted = 0

    def put(self, seq: int, item: Any) -> None:
        self._d[seq] = item
        self._d.move_to_end(seq)
        while len(self._d) > self.size:
            self._d.popitem(last=False)
            self.evicted += 1

    def get(self, seq: int) -> Any:
        return self._d.get(seq)

    def pop(self, seq: int) -> Any:
        return self._d.pop(seq, None)

    def __contains__(self, seq: int) -> bool:
        return seq in self._d

    def __len__(self) -> int:
        return len(self._d)


def class_lut(segmenter_classes: list[str], map_classes: tuple[str, ...], class_map: dict[str, str]) -> np.ndarray:
    """(256,) int8: segmenter class index -> map class index, -1 for ignored classes and 255."""
    lut = np.full(256, -1, np.int8)
    for i, name in enumerate(segmenter_classes[:NO_LABEL]):
        target = class_map.get(name)
        if target is not None and target in map_classes:
            lut[i] = map_classes.index(target)
    return lut


class FusionBuffer:
    """Frames, poses and labels waiting for each other; ``add_*`` return what became ready."""

    def __init__(self, cfg: FusionConfig, map_classes: tuple[str, ...], resolution: float = 0.003) -> None:
        self.cfg = cfg
        self.preprocess = DepthPreprocessor(cfg, resolution)
        self.map_classes = tuple(map_classes)
        self.frames = BoundedBySeq(cfg.buffer_frames)
        self.poses = BoundedBySeq(cfg.buffer_meta)
        self.labels = BoundedBySeq(cfg.buffer_meta)
        self.lost_poses = 0
        self.mismatched = 0
        self._luts: dict[tuple[str, ...], np.ndarray] = {}

    def add_frame(self, frame) -> list[Observation]:
        """A ``Frame``: only depth and intrinsics are kept."""
        it = frame.intrinsics
        self.frames.put(frame.seq, (frame.stamp_ns, np.asarray(frame.depth), float(frame.depth_scale),
                                    (float(it.fx), float(it.fy), float(it.cx), float(it.cy))))
        return self._ready(frame.seq)

    def add_pose(self, pose) -> list[Observation]:
        """A ``Pose``; a frame whose tracking is lost is never fused (its pose is a guess)."""
        if pose.state == "lost":
            self.lost_poses += 1
            self.frames.pop(pose.seq)
            self.labels.pop(pose.seq)
            return []
        self.poses.put(pose.seq, pose)
        return self._ready(pose.seq)

    def add_labels(self, labels) -> list[Observation]:
        self.labels.put(labels.seq, labels)
        return self._ready(labels.seq)

    def map_classes_of(self, labels) -> np.ndarray:
        """The map class image (int8, -1 none) of a ``Labels`` message."""
        key = tuple(labels.classes)
        lut = self._luts.get(key)
        if lut is None:
            lut = self._luts[key] = class_lut(list(key), self.map_classes, self.cfg.class_map)
        out = lut[np.asarray(labels.index)]
        out[np.asarray(labels.confidence) < self.cfg.min_confidence] = -1
        return out

    def _ready(self, seq: int) -> list[Observation]:
        if seq not in self.frames or seq not in self.poses or seq not in self.labels:
            return []
        stamp, depth, scale, (fx, fy, cx, cy) = self.frames.pop(seq)
        pose = self.poses.pop(seq)
        labels = self.labels.pop(seq)
        if np.asarray(labels.index).shape != depth.shape:
            self.mismatched += 1  # labels of another image size: cannot be registered to depth
            return []
        T = np.asarray(pose.T_world_camera, np.float64)
        depth, classes = self.preprocess(depth, scale, (fx, fy, cx, cy), T, self.map_classes_of(labels))
        sig = self.preprocess.sigma_per_m2(fx, fy) if self.cfg.noise_weighted_hits else 0.0
        views = self.preprocess.views if sig > 0 else None
        return [Observation(seq, stamp, depth, scale, fx, fy, cx, cy, classes, T, int(getattr(pose, "epoch", 0)), sig,
                            views)]


def _moved(a: np.ndarray, b: np.ndarray, dist: float, angle_rad: float) -> bool:
    d = np.linalg.norm(a[:3, 3] - b[:3, 3])
    c = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return bool(d >= dist or np.arccos(np.clip(c, -1.0, 1.0)) >= angle_rad)


class ObservationStore:
    """The observations re-integration replays, bounded in count.

    A new observation is kept only if the camera moved since the last kept one; when the store
    is full every second observation of its older half is dropped, so the store always spans
    the whole mission, more densely for the recent part.
    """

    def __init__(self, max_items: int, min_motion: float, min_turn_rad: float = np.radians(5.0)) -> None:
        self.max_items = max_items
        self.min_motion = min_motion
        self.min_turn_rad = min_turn_rad
        self.items: list[Observation] = []

    def add(self, obs: Observation) -> bool:
        if self.items and not _moved(self.items[-1].T_world_camera, obs.T_world_camera,
                                     self.min_motion, self.min_turn_rad):
            return False
        self.items.append(obs)
        if len(self.items) > self.max_items:
            half = len(self.items) // 2
            self.items = self.items[:half][::2] + self.items[half:]
        return True

    def clear(self) -> None:
        self.items.clear()

    @property
    def nbytes(self) -> int:
        return sum(o.nbytes for o in self.items)

    def __len__(self) -> int:
        return len(self.items)


class PoseHistory:
    """The pose each frame seq was fused or tracked with, to carry a keyframe correction over to
    the frames near it (a frame that is not itself a keyframe moves with its nearest one)."""

    def __init__(self, size: int = 20000) -> None:
        self.size = size
        self.seqs = np.zeros(0, np.int64)
        self.poses = np.zeros((0, 4, 4))

    def add(self, seq: int, T: np.ndarray) -> None:
        i = int(np.searchsorted(self.seqs, seq))
        if i < len(self.seqs) and self.seqs[i] == seq:
            self.poses[i] = T
        else:
            self.seqs = np.insert(self.seqs, i, seq)
            self.poses = np.insert(self.poses, i, T, axis=0)
        if len(self.seqs) > self.size:
            self.seqs, self.poses = self.seqs[-self.size:], self.poses[-self.size:]

    def get(self, seq: int) -> np.ndarray | None:
        i = int(np.searchsorted(self.seqs, seq))
        return self.poses[i] if i < len(self.seqs) and self.seqs[i] == seq else None


def corrected_pose(seq: int, T_old: np.ndarray, kf_seqs: np.ndarray, kf_poses: np.ndarray,
                   history: PoseHistory) -> np.ndarray:
    """The pose of frame ``seq`` under a corrected trajectory.

    A keyframe takes its corrected pose. Any other frame takes the correction of the nearest
    keyframe whose old pose is known: ``T_new = T_kf_new @ inv(T_kf_old) @ T_old``. With no
    such keyframe the pose is kept.
    """
    kf_seqs = np.asarray(kf_seqs, np.int64)
    hit = np.nonzero(kf_seqs == seq)[0]
    if len(hit):
        return np.asarray(kf_poses[hit[-1]], np.float64)
    order = np.argsort(np.abs(kf_seqs - seq), kind="stable")
    for j in order:
        old = history.get(int(kf_seqs[j]))
        if old is not None:
            return np.asarray(kf_poses[j], np.float64) @ np.linalg.inv(old) @ T_old
    return T_old
