"""Surface from the neural map: marching cubes on the SDF, and its one-way Chamfer distance.

``extract_mesh`` evaluates the SDF on a grid of step ``mesh_resolution_m`` over the neural points'
bounding box, but only at grid nodes near a neural point (nodes in voxels whose 3x3x3
neighbourhood holds one; the rest is masked out of marching cubes), so the cost follows the
mapped surface, not the box volume. Each voxel's newest point speaks for it (as in tracking).
``mesh_to_points_chamfer`` is the paper's accuracy measure: for points sampled uniformly on the
mesh, the distance to the nearest ground-truth point, summarised as mean / median / p90 (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from services.slam.backend import SlamError
from services.slam.pin.neural_points import LocalMap, NeuralPointMap
from services.slam.pin.voxel_index import VoxelIndex, pack, voxel_coords


class SurfaceError(SlamError):
    """No surface can be extracted (empty map, nothing crosses zero) or compared."""


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float64, world frame
    triangles: np.ndarray  # (T, 3) int64

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` points uniformly on the triangles (area weighted)."""
        tri = self.vertices[self.triangles]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        if len(tri) == 0 or area.sum() <= 0:
            raise SurfaceError("the mesh has no area to sample")
        rng = np.random.default_rng(seed)
        idx = rng.choice(len(tri), size=n, p=area / area.sum())
        a, b = rng.random(n), rng.random(n)
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        t = tri[idx]
        return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])


def extract_mesh(neural_map: NeuralPointMap, resolution_m: float | None = None,
                 local: LocalMap | None = None, bounds: tuple[np.ndarray, np.ndarray] | None = None,
                 min_neighbours: int | None = None, batch: int = 32768) -> Mesh:
    """Marching cubes (scikit-image) on the SDF of ``local`` (default: every neural point).

    Grid nodes with fewer than ``min_neighbours`` (default ``mesh_min_neighbours``) neural
    points among their k nearest are left out: at the rim of the mapped band the SDF is an
    extrapolation, and its stray zero crossings would become surface (PIN-SLAM masks the same
    way)."""
    from skimage.measure import marching_cubes

    c = neural_map.config
    res = float(resolution_m or c.mesh_resolution_m)
    need = int(min_neighbours or c.mesh_min_neighbours)
    if local is None:
        local = neural_map.local_map(torch.arange(len(neural_map), device=neural_map.device))
    if len(local) == 0:
        raise SurfaceError("the neural map is empty")
    pts = local.index.points
    lo = pts.min(0).values.cpu().numpy() - c.voxel_m
    hi = pts.max(0).values.cpu().numpy() + c.voxel_m
    if bounds is not None:
        lo, hi = np.maximum(lo, bounds[0]), np.minimum(hi, bounds[1])
    shape = np.maximum(np.ceil((hi - lo) / res).astype(int) + 1, 2)
    if int(np.prod(shape)) > 60_000_000:
        raise SurfaceError(f"mesh grid {tuple(shape)} too large; raise the resolution or give bounds")
    # Grid nodes whose voxel neighbourhood holds a neural point.
    dilated = VoxelIndex(pts, c.voxel_m)
    axes = [torch.arange(int(s), device=neural_map.device, dtype=torch.float32) * res + float(l)
            for s, l in zip(shape, lo)]
    sdf = np.full(int(np.prod(shape)), np.nan, np.float32)
    flat_nodes = torch.arange(int(np.prod(shape)), device=neural_map.device)
    for i in range(0, len(flat_nodes), batch * 8):
        ids = flat_nodes[i:i + batch * 8]
        ix = ids // (shape[1] * shape[2])
        iy = (ids // shape[2]) % shape[1]
        iz = ids % shape[2]
        x = torch.stack([axes[0][ix], axes[1][iy], axes[2][iz]], 1)
        centre = voxel_coords(x, c.voxel_m)
        near = torch.zeros(len(x), dtype=torch.bool, device=x.device)
        for d in ((0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            near |= dilated.lookup(pack(centre + torch.tensor(d, device=x.device))) >= 0
        sel = torch.nonzero(near).squeeze(1)
        for j in range(0, len(sel), batch):
            s = sel[j:j + batch]
            with torch.no_grad():
                q = neural_map.query(local, x[s])
            ok = q.count >= need
            vals = torch.where(ok, q.sdf, torch.full_like(q.sdf, float("nan")))
            sdf[ids[s].cpu().numpy()] = vals.cpu().numpy()
    vol = sdf.reshape(tuple(shape))
    mask = np.isfinite(vol)
    if not mask.any() or np.nanmin(vol) > 0 or np.nanmax(vol) < 0:
        raise SurfaceError("the SDF has no zero crossing in the mapped band")
    filled = np.where(mask, vol, np.float32(c.voxel_m))  # unmapped: "outside"
    verts, faces, _, _ = marching_cubes(filled, level=0.0, spacing=(res, res, res), mask=mask)
    return Mesh(verts.astype(np.float64) + lo, faces.astype(np.int64))


@dataclass(frozen=True)
class ChamferStats:
    mean_m: float
    median_m: float
    p90_m: float
    samples: int


def mesh_to_points_chamfer(mesh: Mesh, ground_truth: np.ndarray, samples: int = 20000,
                           seed: int = 0) -> ChamferStats:
    """One-way Chamfer: mesh samples -> nearest ground-truth point (the paper's measure)."""
    from scipy.spatial import cKDTree

    gt = np.asarray(ground_truth, np.float64)
    if gt.ndim != 2 or gt.shape[1] != 3 or len(gt) == 0:
        raise SurfaceError("ground truth must be a non-empty N x 3 point array")
    d, _ = cKDTree(gt).query(mesh.sample(samples, seed))
    return ChamferStats(float(d.mean()), float(np.median(d)), float(np.quantile(d, 0.9)), samples)
