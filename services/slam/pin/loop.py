"""Loop closure for the neural map: candidates by proximity, verification by registration, a pose
graph over keyframes, and the neural points (and replayed samples) moved with their anchors.

When a keyframe is made, older keyframes (at least ``loop.min_keyframe_gap`` keyframes back)
whose cameras lie within ``loop.radius_m`` and look within ``loop.max_angle_rad`` are candidates,
nearest first. Each is verified by registering the new keyframe's scan against the old part of
the map: the neural points anchored to the candidate and its ``loop.submap_keyframes``
neighbours on each side, within ``loop_submap_radius_m`` of the candidate's camera. A candidate
is accepted when the registration is trusted, covers ``loop_min_valid_ratio`` of the scan, fits
to ``loop_max_residual_m`` and moves the pose by at most ``loop.max_correction_m``. Each
accepted loop adds the edge (candidate -> new keyframe) to the graph of odometry edges, the graph
is optimised (``services.slam.pose_graph``), and every keyframe's correction
``T_new T_old^-1`` is applied to the points and samples anchored to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from services.slam.config import LoopConfig
from common.se3 import inv, pose_distance
from services.slam.pin.config import PinConfig
from services.slam.pin.neural_points import NeuralPointMap
from services.slam.pin.registration import register
from services.slam.pose_graph import Edge, optimise


@dataclass
class PinKeyframe:
    id: int
    seq: int
    stamp_ns: int
    T_world: np.ndarray
    source: np.ndarray  # registration points, camera frame


def _information(sigma_t: float, sigma_r: float) -> np.ndarray:
    return np.diag([1 / sigma_t**2] * 3 + [1 / sigma_r**2] * 3)


class LoopCloser:
    def __init__(self, loop: LoopConfig, config: PinConfig) -> None:
        self.loop = loop
        self.config = config
        self.edges: list[Edge] = []
        self.loops: list[tuple[int, int]] = []

    def add_odometry(self, kfs: list[PinKeyframe], i: int, j: int) -> None:
        L = self.loop
        self.edges.append(Edge(i, j, inv(kfs[i].T_world) @ kfs[j].T_world,
                               _information(L.odometry_sigma_translation_m, L.odometry_sigma_rotation_rad)))

    def candidates(self, kfs: list[PinKeyframe], kf_id: int) -> list[int]:
        L = self.loop
        cur = kfs[kf_id].T_world
        found = []
        for kf in kfs[: max(0, kf_id - L.min_keyframe_gap + 1)]:
            dt, dr = pose_distance(kf.T_world, cur)
            if dt <= L.radius_m and dr <= L.max_angle_rad:
                found.append((dt, kf.id))
        return [i for _, i in sorted(found)[: L.max_candidates]]

    def try_close(self, kfs: list[PinKeyframe], kf_id: int,
                  neural_map: NeuralPointMap) -> dict[int, np.ndarray] | None:
        """Verify candidates for keyframe ``kf_id``; on success optimise the graph and return the
        per-keyframe corrections ``T_new T_old^-1`` (already applied to ``kfs``)."""
        if not self.loop.enabled:
            return None
        L, c = self.loop, self.config
        cur = kfs[kf_id]
        accepted = []
        for cand in self.candidates(kfs, kf_id):
            anchors = torch.arange(max(0, cand - L.submap_keyframes), cand + L.submap_keyframes + 1)
            ids = neural_map.select(kfs[cand].T_world[:3, 3], c.loop_submap_radius_m, anchors=anchors)
            if len(ids) < c.min_valid_points:
                continue
            local = neural_map.local_map(ids)
            res = register(neural_map, local, cur.source, cur.T_world, c, use_prior=False,
                           max_residual_m=c.loop_max_residual_m)
            if not res.ok or res.valid_ratio < c.loop_min_valid_ratio:
                continue
            dt, dr = pose_distance(cur.T_world, res.T)
            if dt > L.max_correction_m:
                continue
            Z = inv(kfs[cand].T_world) @ res.T
            accepted.append(Edge(cand, kf_id, Z, _information(L.loop_sigma_translation_m,
                                                              L.loop_sigma_rotation_rad)))
        if not accepted:
            return None
        self.edges.extend(accepted)
        self.loops.extend((e.i, e.j) for e in accepted)
        old = [kf.T_world.copy() for kf in kfs]
        new = optimise(old, self.edges, iterations=L.optimiser_iterations, fixed=0)
        corrections = {}
        for kf, T_old, T_new in zip(kfs, old, new):
            kf.T_world = T_new
            corrections[kf.id] = T_new @ inv(T_old)
        return corrections
