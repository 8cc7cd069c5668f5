"""Loop closure: candidates by proximity, verification by registration, pose-graph correction.

When a keyframe is added, older keyframes (outside the tracking window) near its estimated pose
and looking the same way are candidates. Each is verified by registering the new keyframe's
cloud against a submap around the candidate, coarse to fine; a loop is accepted only if the
registration has many inliers, a small residual, non-degenerate geometry and a correction no
larger than the drift the odometry could plausibly have accumulated. Accepted loops become edges of
the pose graph (odometry edges join consecutive keyframes) and the whole graph is re-optimised.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from services.slam.config import LoopConfig, RegistrationConfig, TrackingConfig
from common.se3 import inv, pose_distance
from services.slam.keyframes import KeyframeStore
from services.slam.pose_graph import Edge, optimise
from services.slam.registration import register


def information(sigma_t: float, sigma_r: float) -> np.ndarray:
    return np.diag([1.0 / sigma_t**2] * 3 + [1.0 / sigma_r**2] * 3)


class LoopCloser:
    """Owns the pose graph's edges; corrects keyframe poses in a ``KeyframeStore``."""

    def __init__(self, config: LoopConfig, registration: RegistrationConfig,
                 tracking: TrackingConfig) -> None:
        self.config = config
        # Loop verification trusts geometry only: no motion prior.
        self.registration = replace(registration, prior_sigma_translation_m=1e3,
                                    prior_sigma_rotation_rad=1e3)
        self.tracking = tracking
        self.edges: list[Edge] = []
        self.loops: list[tuple[int, int]] = []

    def reset(self) -> None:
        self.edges.clear()
        self.loops.clear()

    def add_odometry(self, store: KeyframeStore, i: int, j: int) -> None:
        c = self.config
        Z = inv(store[i].T_world) @ store[j].T_world
        self.edges.append(Edge(i, j, Z, information(c.odometry_sigma_translation_m,
                                                    c.odometry_sigma_rotation_rad)))

    def try_close(self, store: KeyframeStore, new_id: int) -> list[tuple[int, int]]:
        """Look for loops from keyframe ``new_id``; on success optimise and return the new loops."""
        c = self.config
        if not c.enabled:
            return []
        new = store[new_id]
        recent = set(range(max(0, new_id - c.min_keyframe_gap + 1), new_id + 1)) | set(store.window)
        candidates = store.nearest(new.T_world, c.max_candidates, exclude=recent,
                                   radius=c.radius_m, max_angle=c.max_angle_rad)
        accepted = []
        for cand in candidates:
            Z = self.verify(store, cand, new_id)
            if Z is None:
                continue
            self.edges.append(Edge(cand, new_id, Z, information(c.loop_sigma_translation_m,
                                                                c.loop_sigma_rotation_rad)))
            accepted.append((cand, new_id))
        if accepted:
            self.loops.extend(accepted)
            poses = optimise([kf.T_world for kf in store.frames], self.edges,
                             iterations=c.optimiser_iterations)
            for kf, T in zip(store.frames, poses):
                kf.T_world = T
            store.moved()
        return accepted

    def verify(self, store: KeyframeStore, cand: int, new_id: int) -> np.ndarray | None:
        """Measured ``T_cand^-1 T_new`` if the registration verifies the loop, else ``None``."""
        c = self.config
        model = store.submap(cand, c.submap_keyframes)
        T_rel0 = inv(store[cand].T_world) @ store[new_id].T_world
        T_rel = T_rel0
        gate = self.registration.max_correspondence_m
        result = None
        for g in (4 * gate, 2 * gate, gate):
            result = register(store[new_id].source, model, T_rel, self.registration,
                              max_correspondence_m=g)
            T_rel = result.T
        assert result is not None
        dt, dr = pose_distance(T_rel0, T_rel)
        if (result.inlier_ratio < c.min_inlier_ratio or result.residual > c.max_residual_m
                or result.min_eigenvalue < self.tracking.degeneracy_min_eigenvalue
                or dt > c.max_correction_m or dr > self.tracking.max_correction_rad):
            return None
        return T_rel
