"""Surface from the neural map: marching cubes on the SDF, and its one-way Chamfer distance.

``extract_mesh`` evaluates the SDF on a grid of step ``mesh_resolution_m`` over the neural points'
bounding box, but only at grid nodes near a neural point (nodes in voxels whose 3x3x3
neighbourhood holds one; the rest is masked out of marching cubes), so the cost follows the
mapped surface, not the box volume. Each voxel's newest point speaks for it (as in tracking).
``mesh_to_points_chamfer`` is the paper's accuracy measure: for points sampled uniformly on the
mesh, the distance to the nearest ground-truth point, summarised as mean / std / median (metres),
computed by the evaluation tool's ``services.slam.evaluation.surface_errors`` (which reuses the
mapper's ``one_way_chamfer``). ``write_mesh`` / ``read_mesh`` store meshes (PLY via Open3D) for
``stembot slam run --mesh-out`` and ``stembot slam eval --mesh``.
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
                 min_neighbours: int | None = None, batch: int = 32768, block_nodes: int = 64) -> Mesh:
    """Marching cubes (scikit-image) on the SDF of ``local`` (default: every neural point).

    Grid nodes with fewer than ``min_neighbours`` (default ``mesh_min_neighbours``) neural
    points among their k nearest are left out: at the rim of the mapped band the SDF is an
    extrapolation, and its stray zero crossings would become surface (PIN-SLAM masks the same
    way). The grid is processed in cubic blocks of ``block_nodes`` nodes that share their
    boundary layer, and only blocks that hold neural points are evaluated, so a whole climb
    (a sparse band of surface in a metre-sized box) meshes in memory and time that follow the
    surface, not the box."""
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
    if np.any(hi <= lo):
        raise SurfaceError("the bounds hold no part of the neural map")
    shape = np.maximum(np.ceil((hi - lo) / res).astype(int) + 1, 2)
    dilated = VoxelIndex(pts, c.voxel_m)
    # Blocks (of block_nodes - 1 cells, so neighbours share a node layer) within two voxels of a
    # neural point (the reach of the node mask below).
    step = (block_nodes - 1) * res
    p = pts.cpu().numpy().astype(np.float64)
    near_blocks = set()
    for corner in np.array(np.meshgrid(*[[-2 * c.voxel_m, 2 * c.voxel_m]] * 3)).reshape(3, -1).T:
        b = np.floor((p + corner - lo) / step).astype(np.int64)
        b = b[np.all((b >= 0) & (b * (block_nodes - 1) < shape - 1), axis=1)]
        near_blocks.update(map(tuple, np.unique(b, axis=0)))
    verts, faces, n_verts = [], [], 0
    for b in sorted(near_blocks):
        start = np.asarray(b) * (block_nodes - 1)
        bshape = np.minimum(shape - start, block_nodes)
        if np.any(bshape < 2):
            continue
        blo = lo + start * res
        vol = _sdf_block(neural_map, local, dilated, blo, bshape, res, need, batch)
        mask = np.isfinite(vol)
        if mask.sum() < 8 or np.nanmin(vol) > 0 or np.nanmax(vol) < 0:
            continue
        filled = np.where(mask, vol, np.float32(c.voxel_m))  # unmapped: "outside"
        try:
            v, f, _, _ = marching_cubes(filled, level=0.0, spacing=(res, res, res), mask=mask)
        except (ValueError, RuntimeError):  # no surface inside the mask of this block
            continue
        verts.append(v.astype(np.float64) + blo)
        faces.append(f.astype(np.int64) + n_verts)
        n_verts += len(v)
    if not verts:
        raise SurfaceError("the SDF has no zero crossing in the mapped band")
    return Mesh(np.concatenate(verts), np.concatenate(faces))


def _sdf_block(neural_map: NeuralPointMap, local: LocalMap, dilated: VoxelIndex, lo: np.ndarray,
               shape: np.ndarray, res: float, need: int, batch: int) -> np.ndarray:
    """SDF on the grid ``lo + res * (i, j, k)`` of ``shape``; NaN at nodes away from neural points
    (no point in the node's voxel or its 6 face neighbours) or with fewer than ``need`` of them."""
    c = neural_map.config
    dev = neural_map.device
    axes = [torch.arange(int(s), device=dev, dtype=torch.float32) * res + float(l) for s, l in zip(shape, lo)]
    total = int(np.prod(shape))
    sdf = np.full(total, np.nan, np.float32)
    flat_nodes = torch.arange(total, device=dev)
    for i in range(0, total, batch * 8):
        ids = flat_nodes[i:i + batch * 8]
        ix = ids // int(shape[1] * shape[2])
        iy = (ids // int(shape[2])) % int(shape[1])
        iz = ids % int(shape[2])
        x = torch.stack([axes[0][ix], axes[1][iy], axes[2][iz]], 1)
        centre = voxel_coords(x, c.voxel_m)
        near = torch.zeros(len(x), dtype=torch.bool, device=dev)
        for d in ((0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            near |= dilated.lookup(pack(centre + torch.tensor(d, device=dev))) >= 0
        sel = torch.nonzero(near).squeeze(1)
        for j in range(0, len(sel), batch):
            s = sel[j:j + batch]
            with torch.no_grad():
                q = neural_map.query(local, x[s])
            ok = q.count >= need
            vals = torch.where(ok, q.sdf, torch.full_like(q.sdf, float("nan")))
            sdf[ids[s].cpu().numpy()] = vals.cpu().numpy()
    return sdf.reshape(tuple(int(v) for v in shape))


def write_mesh(path: str, mesh: Mesh) -> None:
    """Write ``mesh`` as a PLY (or any format Open3D writes, by the file's extension)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                  o3d.utility.Vector3iVector(mesh.triangles.astype(np.int32)))
    if not o3d.io.write_triangle_mesh(str(path), m):
        raise SurfaceError(f"cannot write the mesh to {path!r}")


def read_mesh(path: str) -> Mesh:
    """A triangle mesh from a PLY / OBJ / STL file (Open3D). Raises ``SurfaceError``."""
    import os

    import open3d as o3d

    if not os.path.isfile(path):
        raise SurfaceError(f"mesh file {path!r} does not exist")
    m = o3d.io.read_triangle_mesh(str(path))
    verts, tris = np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)
    if len(verts) == 0 or len(tris) == 0:
        raise SurfaceError(f"{path!r} holds no triangle mesh")
    return Mesh(verts, tris)


def mesh_to_points_chamfer(mesh: Mesh, ground_truth: np.ndarray, samples: int = 20000,
                           seed: int = 0, labels: np.ndarray | None = None):
    """One-way Chamfer: mesh samples -> nearest ground-truth point (the paper's measure), as the
    evaluation tool computes it (``services.slam.evaluation.surface_errors``)."""
    from services.slam.evaluation import surface_errors

    gt = np.asarray(ground_truth, np.float64)
    if gt.ndim != 2 or gt.shape[1] != 3 or len(gt) == 0:
        raise SurfaceError("ground truth must be a non-empty N x 3 point array")
    return surface_errors(mesh.sample(samples, seed), gt, labels)
