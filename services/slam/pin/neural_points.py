"""The neural point map: voxel-hashed points with features, orientations and times; SDF queries.

Each neural point has a position (world frame), an 8-D latent feature, an orientation quaternion
(w, x, y, z; identity at creation, rotated when loop closure moves the point), the frame that
created it and the frame and travelled distance of its last update, and an anchor keyframe (the
tracking reference when it was made): a pose-graph correction of that keyframe moves the point.

Queries go through a ``LocalMap``: the points within ``local_radius_m`` of the sensor and within
``local_travel_m`` of travelled distance since their last update, one per voxel (the newest),
indexed by ``VoxelIndex``. The SDF at x is the inverse-distance-weighted blend of the decoder's
prediction from each of the ``k`` nearest local points,

    sdf(x) = sum_i w_i v D(f_i, R_i^T (x - p_i) / v),   w_i = (1 / d_i) / sum_j (1 / d_j),

which is differentiable in x (analytic gradients for registration and the Eikonal term) and in
the features f_i (mapping).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from services.slam.pin.config import PinConfig
from services.slam.pin.decoder import SdfDecoder
from services.slam.pin.voxel_index import VoxelIndex


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) ordered (w, x, y, z)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of one rotation matrix (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q) * (1.0 if q[0] >= 0 else -1.0)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of quaternions (..., 4), (w, x, y, z)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], dim=-1)


@dataclass
class LocalMap:
    """The indexed subset of the map that queries see. ``features`` is a trainable copy."""

    ids: torch.Tensor  # global point ids, in index slot order
    index: VoxelIndex
    rotations: torch.Tensor  # (L, 3, 3)
    features: torch.Tensor  # (L, F)

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class SdfQuery:
    sdf: torch.Tensor  # (N,) metres (0 where count == 0)
    count: torch.Tensor  # (N,) neighbours found (0..k)


class NeuralPointMap:
    """All neural points of one session, the shared decoder, and SDF queries (see module doc)."""

    def __init__(self, config: PinConfig, device: torch.device) -> None:
        self.config = config
        self.device = device
        gen = torch.Generator().manual_seed(config.seed)
        self.decoder = SdfDecoder(config.feature_dim, config.hidden_dim)
        with torch.no_grad():  # deterministic initialisation, then to the device
            for p in self.decoder.parameters():
                p.copy_(torch.empty_like(p).uniform_(-1, 1, generator=gen) * (1.0 / np.sqrt(p.shape[-1])))
        self.decoder.to(device)
        self._gen = gen
        f = config.feature_dim
        self.positions = torch.zeros((0, 3), device=device)
        self.features = torch.zeros((0, f), device=device)
        self.quaternions = torch.zeros((0, 4), device=device)
        self.created = torch.zeros(0, dtype=torch.int64, device=device)
        self.updated = torch.zeros(0, dtype=torch.int64, device=device)
        self.travel = torch.zeros(0, device=device)
        self.anchor = torch.zeros(0, dtype=torch.int64, device=device)

    def __len__(self) -> int:
        return len(self.positions)

    # -- building ------------------------------------------------------------------------------

    def add_points(self, world_points: torch.Tensor, local: LocalMap | None, frame: int,
                   anchor: int, travel: float) -> int:
        """Create a neural point in every voxel of ``world_points`` that the local map lacks.

        Returns the number of new points. New features start small and random (a zero feature
        would give every new point the same SDF, and its gradient would be symmetric)."""
        if len(world_points) == 0:
            return 0
        pts = world_points.to(self.device, torch.float32)
        if local is not None and len(local):
            pts = pts[~local.index.contains(pts)]
        if len(pts) == 0:
            return 0
        pts = VoxelIndex(pts, self.config.voxel_m).points  # one per voxel
        n = len(pts)
        feats = (torch.randn((n, self.config.feature_dim), generator=self._gen) * 0.01).to(self.device)
        quat = torch.zeros((n, 4), device=self.device)
        quat[:, 0] = 1.0
        self.positions = torch.cat([self.positions, pts])
        self.features = torch.cat([self.features, feats])
        self.quaternions = torch.cat([self.quaternions, quat])
        self.created = torch.cat([self.created, torch.full((n,), frame, dtype=torch.int64, device=self.device)])
        self.updated = torch.cat([self.updated, torch.full((n,), frame, dtype=torch.int64, device=self.device)])
        self.travel = torch.cat([self.travel, torch.full((n,), float(travel), device=self.device)])
        self.anchor = torch.cat([self.anchor, torch.full((n,), anchor, dtype=torch.int64, device=self.device)])
        return n

    def select(self, centre: np.ndarray, radius: float, travel: float | None = None,
               travel_window: float | None = None, anchors: torch.Tensor | None = None) -> torch.Tensor:
        """Ids of points within ``radius`` of ``centre`` (and, optionally, updated within
        ``travel_window`` of ``travel``, or anchored to one of ``anchors``)."""
        if len(self) == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        c = torch.as_tensor(np.asarray(centre, np.float32), device=self.device)
        keep = ((self.positions - c) ** 2).sum(1) <= radius * radius
        if travel is not None and travel_window is not None:
            keep &= (travel - self.travel) <= travel_window
        if anchors is not None:
            keep &= torch.isin(self.anchor, anchors.to(self.device))
        return torch.nonzero(keep).squeeze(1)

    def local_map(self, ids: torch.Tensor) -> LocalMap:
        """Index the points ``ids`` (newest wins where two share a voxel after a loop closure)."""
        ids = ids.to(self.device)
        index = VoxelIndex(self.positions[ids], self.config.voxel_m,
                           priority=self.updated[ids].to(torch.float64), ids=ids)
        gid = index.ids
        return LocalMap(gid, index, quat_to_matrix(self.quaternions[gid]), self.features[gid].clone())

    def store_features(self, local: LocalMap, frame: int, travel: float,
                       touched: torch.Tensor | None = None) -> None:
        """Write trained local features back; mark the points that took part as updated."""
        with torch.no_grad():
            self.features[local.ids] = local.features.detach()
            ids = local.ids if touched is None else local.ids[touched]
            self.updated[ids] = frame
            self.travel[ids] = float(travel)

    # -- queries -----------------------------------------------------------------------------

    def query(self, local: LocalMap, x: torch.Tensor) -> SdfQuery:
        """SDF (metres) at world points ``x (N, 3)`` through ``local``; differentiable in x and
        ``local.features``. Queries with no neighbour get SDF 0 and count 0."""
        c = self.config
        v = c.voxel_m
        slots, dist = local.index.knn(x, c.knn)
        valid = slots >= 0
        count = valid.sum(1)
        inv = torch.where(valid, 1.0 / (dist + 1e-3 * v), torch.zeros_like(dist))
        w = inv / inv.sum(1, keepdim=True).clamp_min(1e-12)
        s = slots.clamp(min=0)
        rel = x[:, None, :] - local.index.points[s]  # (N, k, 3)
        off = torch.einsum("nkji,nkj->nki", local.rotations[s], rel) / v  # R^T (x - p) / v
        sdf_k = self.decoder(local.features[s], off) * v
        sdf = (w * sdf_k).sum(1)
        return SdfQuery(sdf, count)

    def query_with_gradient(self, local: LocalMap, x: torch.Tensor,
                            batch: int = 16384) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """SDF (N,), its analytic gradient in x (N, 3) and neighbour counts (N,), no graph kept."""
        sdf_out, grad_out, cnt_out = [], [], []
        feats = local.features.detach()
        saved = local.features
        local.features = feats
        try:
            for i in range(0, len(x), batch):
                xb = x[i:i + batch].detach().clone().requires_grad_(True)
                with torch.enable_grad():
                    q = self.query(local, xb)
                    (g,) = torch.autograd.grad(q.sdf.sum(), xb)
                sdf_out.append(q.sdf.detach())
                grad_out.append(g.detach())
                cnt_out.append(q.count)
        finally:
            local.features = saved
        if not sdf_out:
            z = torch.zeros(0, device=self.device)
            return z, torch.zeros((0, 3), device=self.device), torch.zeros(0, dtype=torch.int64, device=self.device)
        return torch.cat(sdf_out), torch.cat(grad_out), torch.cat(cnt_out)

    # -- deformation (loop closure) --------------------------------------------------------------

    def move_with_anchors(self, corrections: dict[int, np.ndarray]) -> None:
        """Apply ``T_new @ T_old^-1`` of each anchor keyframe to its points (position and
        orientation), so each point's piece of the SDF moves rigidly with its keyframe."""
        if len(self) == 0 or not corrections:
            return
        with torch.no_grad():
            for kf, D in corrections.items():
                sel = torch.nonzero(self.anchor == int(kf)).squeeze(1)
                if len(sel) == 0:
                    continue
                R = torch.as_tensor(D[:3, :3], dtype=torch.float32, device=self.device)
                t = torch.as_tensor(D[:3, 3], dtype=torch.float32, device=self.device)
                self.positions[sel] = self.positions[sel] @ R.T + t
                q = torch.as_tensor(matrix_to_quat(D[:3, :3]), dtype=torch.float32, device=self.device)
                qs = quat_multiply(q.expand(len(sel), 4), self.quaternions[sel])
                self.quaternions[sel] = qs / qs.norm(dim=1, keepdim=True)

    def clear(self) -> None:
        self.__init__(self.config, self.device)
