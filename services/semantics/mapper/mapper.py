"""The mapper's whole job, without the bus: messages in, map deltas out.

``Mapper`` matches frames, poses and labels (``FusionBuffer``), fuses each complete frame into
the semantic OcTree, and returns the ``MapDelta`` to publish: the voxels that changed, with
their full new state, numbered by ``seq`` within an ``epoch``. A corrected trajectory
(``slam/trajectory``) starts a new epoch: the tree is rebuilt from the stored observations under
the corrected poses, and the first delta of the epoch (``full``) carries the whole map.
``snapshot()`` is the answer of the ``map/snapshot`` queryable.

Epoch numbers start from the wall-clock second the mapper started, so a restarted mapper never
reuses an epoch a consumer still holds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from common.messages import MapDelta, MapSnapshot, now_ns
from services.semantics.mapper.config import MapperConfig
from services.semantics.mapper.fusion import (FusionBuffer, Observation, ObservationStore, PoseHistory,
                                              corrected_pose)
from services.semantics.mapper.logodds import decide
from services.semantics.mapper.octree import SemanticOctree


@dataclass
class MapperStats:
    fused: int = 0
    reintegrations: int = 0
    last_fuse_ms: float = 0.0
    fuse_ms: list[float] = field(default_factory=list)
    last_changed: int = 0

    def as_dict(self) -> dict:
        recent = self.fuse_ms[-50:]
        return {"fused": self.fused, "reintegrations": self.reintegrations,
                "fuse_ms_mean": round(float(np.mean(recent)), 1) if recent else 0.0,
                "last_changed": self.last_changed}


class Mapper:
    """Frames, poses, labels and trajectories in; ``MapDelta`` messages out."""

    def __init__(self, cfg: MapperConfig | None = None, epoch: int | None = None) -> None:
        self.cfg = cfg or MapperConfig()
        self.cfg.validate()
        self.tree = SemanticOctree(self.cfg.octree)
        self.buffer = FusionBuffer(self.cfg.fusion, self.cfg.octree.classes, self.cfg.octree.resolution)
        self.store = ObservationStore(self.cfg.fusion.store_max, self.cfg.fusion.store_min_motion)
        self.history = PoseHistory()
        self.epoch = int(time.time()) if epoch is None else int(epoch)
        self.seq = 0
        self.slam_epoch = 0
        self._trajectory: tuple[np.ndarray, np.ndarray, PoseHistory] | None = None
        self.stats = MapperStats()
        self._dtype = np.dtype(self.cfg.delta_dtype)

    @property
    def classes(self) -> list[str]:
        return list(self.cfg.octree.classes)

    # -- inputs ---------------------------------------------------------------------------------
    def accept_frame(self, frame) -> list[Observation]:
        """Buffer a ``Frame``; returns the observations it completed (cheap: no fusion)."""
        return self.buffer.add_frame(frame)

    def accept_pose(self, pose) -> list[Observation]:
        if pose.state != "lost":
            self.history.add(pose.seq, np.asarray(pose.T_world_camera, np.float64))
        return self.buffer.add_pose(pose)

    def accept_labels(self, labels) -> list[Observation]:
        return self.buffer.add_labels(labels)

    def on_frame(self, frame) -> list[MapDelta]:
        return self.fuse_ready(self.accept_frame(frame))

    def on_pose(self, pose) -> list[MapDelta]:
        return self.fuse_ready(self.accept_pose(pose))

    def on_labels(self, labels) -> list[MapDelta]:
        return self.fuse_ready(self.accept_labels(labels))

    def on_trajectory(self, traj) -> list[MapDelta]:
        """Re-integrate every stored observation under the corrected poses, in a new epoch."""
        seqs = np.asarray(traj.seqs, np.int64)
        poses = np.asarray(traj.poses, np.float64).reshape(-1, 4, 4)
        self.slam_epoch = max(self.slam_epoch, int(traj.epoch))
        # the keyframes' poses before this correction: what the stored poses are relative to
        before = PoseHistory(len(seqs) + 1)
        for s in seqs:
            T_old = self.history.get(int(s))
            if T_old is not None:
                before.add(int(s), T_old)
        self._trajectory = (seqs, poses, before)
        for obs in self.store.items:
            obs.T_world_camera = corrected_pose(obs.seq, obs.T_world_camera, seqs, poses, before)
            obs.pose_epoch = self.slam_epoch
        for s, T in zip(seqs, poses):
            self.history.add(int(s), T)
        self.tree.clear()
        for obs in self.store.items:
            self.tree.insert_scan(obs.scan(), changes=False)
        self.stats.reintegrations += 1
        return [self.open_epoch(self.epoch + 1)]

    # -- outputs --------------------------------------------------------------------------------
    def open_epoch(self, epoch: int | None = None) -> MapDelta:
        """Start an epoch: seq 0, a ``full`` delta with the whole current map."""
        if epoch is not None:
            self.epoch = int(epoch)
        self.seq = 0
        index, val = self.tree.voxels()
        return self._delta(index, val, None, full=True, frame_seq=-1)

    def snapshot(self, occupied_only: bool = False) -> MapSnapshot:
        """The whole map at (epoch, seq); ``occupied_only`` leaves free voxels out (for viewers
        and evaluation; a replica needs them all)."""
        index, val = self.tree.voxels()
        if occupied_only and len(val):
            m = decide(val) > 0
            index, val = index[m], val[m]
        return MapSnapshot(epoch=self.epoch, seq=self.seq, stamp_ns=now_ns(), resolution=self.tree.resolution,
                           classes=self.classes, keys=np.ascontiguousarray(index, np.int32),
                           logodds=np.ascontiguousarray(val, self._dtype))

    def fuse(self, obs: Observation) -> MapDelta:
        """Fuse one observation; returns the delta of the voxels it changed."""
        t0 = time.perf_counter()
        changes = self.tree.insert_scan(obs.scan())
        self.store.add(obs)
        self.history.add(obs.seq, obs.T_world_camera)
        self.stats.fused += 1
        self.stats.last_changed = len(changes)
        ms = (time.perf_counter() - t0) * 1e3
        self.stats.last_fuse_ms = ms
        self.stats.fuse_ms.append(ms)
        del self.stats.fuse_ms[:-200]
        every = self.cfg.snapshot_every
        if every and self.stats.fused % every == 0:
            return self.open_epoch()  # same epoch, reopened: a full delta heals any replica
        self.seq += 1
        removed = changes.removed if len(changes.removed) else None
        return self._delta(changes.index, changes.logodds, removed, full=False, frame_seq=obs.seq)

    def fuse_ready(self, ready: list[Observation]) -> list[MapDelta]:
        """Fuse complete observations (in order); one delta each."""
        out = []
        for obs in ready:
            if obs.pose_epoch < self.slam_epoch and self._trajectory is not None:
                # tracked before the latest loop closure: move it with the corrected keyframes
                seqs, poses, before = self._trajectory
                obs.T_world_camera = corrected_pose(obs.seq, obs.T_world_camera, seqs, poses, before)
                obs.pose_epoch = self.slam_epoch
            out.append(self.fuse(obs))
        return out

    def _delta(self, index, val, removed, *, full: bool, frame_seq: int) -> MapDelta:
        return MapDelta(epoch=self.epoch, seq=self.seq, stamp_ns=now_ns(), resolution=self.tree.resolution,
                        classes=self.classes, keys=np.ascontiguousarray(index, np.int32),
                        logodds=np.ascontiguousarray(val, self._dtype),
                        removed=None if removed is None else np.ascontiguousarray(removed, np.int32),
                        full=full, frame_seq=frame_seq)

    def info(self) -> dict:
        st = self.tree.stats()
        return {**self.stats.as_dict(), "epoch": self.epoch, "seq": self.seq, "blocks": st.blocks,
                "pruned_blocks": st.pruned_blocks, "known_voxels": st.known_voxels,
                "occupied_voxels": st.occupied_voxels, "tree_mb": round(st.memory_bytes / 1e6, 1),
                "stored_observations": len(self.store), "store_mb": round(self.store.nbytes / 1e6, 1),
                "waiting_frames": len(self.buffer.frames), "lost_poses": self.buffer.lost_poses,
                "sigma_d_px": round(self.buffer.preprocess.sigma_px, 3), **self.buffer.preprocess.stats.as_dict()}
