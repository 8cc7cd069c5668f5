"""Local geometry of the traversable manifold: a normal n and a branch heading b at every centroid.

Paper, "Local Geometry Estimation": the traversable voxel centroids go into a k-d tree; n is the
smallest principal component of the neighbours within r_normal, b the axis of the stem from a
PCA over r_branch. Here:

* n: PCA of the neighbours within ``r_normal``; where fewer than ``normal_min_neighbors`` fall
  inside (thin stems, coarse maps) the ``normal_knn`` nearest neighbours are used instead, and
  the radius actually used is kept so that an update knows whose neighbourhood it touched.
* b: PCA over the r_branch neighbourhood, solved in the tangent plane at p (the robot's heading
  lies on the surface). ``branch_method`` picks the positions (the paper's largest component) or
  the neighbour normals (the tangent direction they are most perpendicular to, the cylinder
  axis); see ``ManifoldConfig.branch_method`` for why the default is the latter.
* The r_branch neighbourhood is a union of moment cells (count, sum p, sum p p^T, sum n n^T per
  cell): exact moments at O(cells) cost, the ball's edge blurred by one cell.
* Canonical signs: n points away from the local centre within ``r_orient`` (outwards); b has a
  non-negative z (distal is up for a plant). The planner's states carry sign bits on top.

``Manifold.updated(points)`` recomputes n only for points whose neighbourhood contains a point
that appeared or vanished, and b only for points whose n changed or whose cell moments changed.
No I/O, no Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from services.planner.config import ManifoldConfig
from services.planner.errors import PlannerInputError

_QUANTUM = 1e-5  # 10 um: identifies the same centroid across map versions
_BIAS = 1 << 20


def point_codes(points: np.ndarray) -> np.ndarray:
    """One int64 per point (10 um grid, +-10 m range), equal for equal centroids."""
    q = np.round(points / _QUANTUM).astype(np.int64) + _BIAS
    if (q < 0).any() or (q >= 2 * _BIAS).any():
        raise PlannerInputError("traversable centroids beyond +-10 m of the origin")
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


@dataclass
class UpdateStats:
    """What an update recomputed (the rest was carried over)."""

    points: int
    added: int
    removed: int
    normals_recomputed: int
    branches_recomputed: int


class Manifold:
    """n and b (canonical signs) at every traversable centroid, with its k-d tree."""

    def __init__(self, points: np.ndarray, config: ManifoldConfig | None = None) -> None:
        self.config = config or ManifoldConfig()
        self.points = _check_points(points)
        self.tree = cKDTree(self.points)
        self.codes = point_codes(self.points)
        n = len(self.points)
        self._raw_normals = np.zeros((n, 3))
        self.normal_radius = np.zeros(n)
        self.normal_fallback = np.zeros(n, dtype=bool)
        self._raw_headings = np.zeros((n, 3))
        self._cells: _Cells | None = None
        self.normals = np.zeros((n, 3))
        self.headings = np.zeros((n, 3))
        if n:
            everything = np.arange(n)
            self._estimate_normals(everything)
            self._cells = _Cells.build(self.points, self._raw_normals, self.config)
            self._estimate_headings(everything)
            self._orient()

    def __len__(self) -> int:
        return len(self.points)

    # -- update -------------------------------------------------------------------------------
    def updated(self, points: np.ndarray) -> tuple["Manifold", UpdateStats]:
        """A manifold for ``points`` that reuses every estimate the change did not reach."""
        points = _check_points(points)
        new = Manifold.__new__(Manifold)
        new.config = self.config
        new.points = points
        new.tree = cKDTree(points)
        new.codes = point_codes(points)
        n = len(points)
        old_sorted = np.argsort(self.codes)
        pos = np.searchsorted(self.codes[old_sorted], new.codes)
        pos = np.minimum(pos, max(len(self.codes) - 1, 0))
        found = (len(self.codes) > 0) & (self.codes[old_sorted][pos] == new.codes) if len(self.codes) else np.zeros(n, bool)
        old_of_new = np.where(found, old_sorted[pos], -1) if len(self.codes) else np.full(n, -1)
        kept_old = np.zeros(len(self.points), dtype=bool)
        kept_old[old_of_new[found]] = True
        changed = np.concatenate([points[~found], self.points[~kept_old]])
        stats = UpdateStats(n, int((~found).sum()), int((~kept_old).sum()), 0, 0)
        new._raw_normals = np.zeros((n, 3))
        new.normal_radius = np.zeros(n)
        new.normal_fallback = np.zeros(n, dtype=bool)
        new._raw_headings = np.zeros((n, 3))
        new.normals = np.zeros((n, 3))
        new.headings = np.zeros((n, 3))
        new._cells = None
        if n == 0:
            return new, stats
        src = old_of_new[found]
        new._raw_normals[found] = self._raw_normals[src]
        new.normal_radius[found] = self.normal_radius[src]
        new.normal_fallback[found] = self.normal_fallback[src]
        new._raw_headings[found] = self._raw_headings[src]
        redo_n = ~found
        if len(changed):
            d, _ = cKDTree(changed).query(points[found])
            redo_n[np.flatnonzero(found)[d <= self.normal_radius[src] + 1e-12]] = True
        new._estimate_normals(np.flatnonzero(redo_n))
        new._cells = _Cells.build(points, new._raw_normals, new.config)
        redo_b = redo_n.copy()
        if self._cells is not None:
            redo_b |= new._cells.changed_since(self._cells)[new._cells.cell_of]
        else:
            redo_b[:] = True
        new._estimate_headings(np.flatnonzero(redo_b))
        new._orient()
        stats.normals_recomputed = int(redo_n.sum())
        stats.branches_recomputed = int(redo_b.sum())
        return new, stats

    # -- estimation ---------------------------------------------------------------------------
    def _estimate_normals(self, idx: np.ndarray) -> None:
        if len(idx) == 0:
            return
        cfg = self.config
        pts = self.points
        pairs = cKDTree(pts[idx]).sparse_distance_matrix(self.tree, cfg.r_normal, output_type="ndarray")
        row, col = pairs["i"], pairs["j"]
        m = len(idx)
        count = np.bincount(row, minlength=m).astype(float)
        d = pts[col] - pts[idx][row]
        cov = _pair_covariance(row, d, count, m)
        radius = np.full(m, cfg.r_normal)
        few = count < cfg.normal_min_neighbors
        if few.any():
            k = min(cfg.normal_knn, len(pts))
            dist, nn = self.tree.query(pts[idx[few]], k=k)
            dist, nn = dist.reshape(len(dist), -1), nn.reshape(len(nn), -1)
            local = pts[nn] - pts[idx[few]][:, None, :]
            mu = local.mean(axis=1)
            cov[few] = np.einsum("nki,nkj->nij", local, local) / k - np.einsum("ni,nj->nij", mu, mu)
            radius[few] = np.maximum(dist[:, -1], cfg.r_normal)
        _, vec = np.linalg.eigh(cov)
        self._raw_normals[idx] = vec[:, :, 0]
        self.normal_radius[idx] = radius
        self.normal_fallback[idx] = few

    def _estimate_headings(self, idx: np.ndarray) -> None:
        if len(idx) == 0:
            return
        cells = self._cells
        n = self._raw_normals[idx]
        t1, t2 = tangent_basis(n)
        basis = np.stack([t1, t2], axis=2)  # (m, 3, 2)
        cell = cells.cell_of[idx]
        if self.config.branch_method == "position":
            mat = cells.agg_cov[cell]
            pick = 1  # largest: the axis of maximum positional variance
        else:
            mat = cells.agg_nn[cell]
            pick = 0  # smallest: the direction the normals are perpendicular to
        m2 = np.einsum("nia,nij,njb->nab", basis, mat, basis)
        _, vec = np.linalg.eigh(m2)
        b = np.einsum("nia,na->ni", basis, vec[:, :, pick])
        self._raw_headings[idx] = b / np.linalg.norm(b, axis=1, keepdims=True)

    def _orient(self) -> None:
        """Canonical signs: n outwards from the local centre, b with z >= 0."""
        centre = self._cells.orient_centre
        b = self._raw_headings.copy()
        # z decides while b is off the horizontal by > ~12 deg, then x, then y: thresholds well
        # above the estimation noise, so neighbours on a horizontal branch agree.
        key = np.where(np.abs(b[:, 2]) > 0.2, b[:, 2], np.where(np.abs(b[:, 0]) > 0.2, b[:, 0], b[:, 1]))
        b[key < 0] *= -1
        out = self.points - centre
        out -= np.sum(out * b, axis=1, keepdims=True) * b
        n = self._raw_normals.copy()
        n[np.sum(n * out, axis=1) < 0] *= -1
        self.normals = n
        self.headings = b


class _Cells:
    """Moment cells: the r_branch and r_orient neighbourhoods as unions of cells."""

    def __init__(self) -> None:
        self.codes = np.zeros(0, np.int64)
        self.cell_of = np.zeros(0, np.int64)
        self.agg = np.zeros((0, 4))
        self.agg_cov = np.zeros((0, 3, 3))
        self.agg_nn = np.zeros((0, 3, 3))
        self.orient_centre = np.zeros((0, 3))

    @classmethod
    def build(cls, points: np.ndarray, normals: np.ndarray, cfg: ManifoldConfig) -> "_Cells":
        self = cls()
        # A fixed grid (world origin), so that an update changes only the cells it touches.
        # Sums of absolute coordinates (~1 m) keep covariances of mm-scale spreads to ~1e-12.
        origin = np.zeros(3)
        p = points - origin
        self.codes, self.cell_of, mom = _cell_moments(p, normals, cfg.branch_cell, with_normals=True)
        means = mom[:, 1:4] / mom[:, :1]
        self.agg = _neighbour_sum(means, mom, cfg.r_branch, cfg.branch_sigma)
        c = self.agg[:, :1]
        mu = self.agg[:, 1:4] / c
        self.agg_cov = self.agg[:, 4:13].reshape(-1, 3, 3) / c[:, :, None] - np.einsum("ni,nj->nij", mu, mu)
        self.agg_nn = self.agg[:, 13:22].reshape(-1, 3, 3) / c[:, :, None]
        _, ocell, omom = _cell_moments(p, normals, cfg.r_orient / 2, with_normals=False)
        omeans = omom[:, 1:4] / omom[:, :1]
        oagg = _neighbour_sum(omeans, omom, cfg.r_orient)
        self.orient_centre = (oagg[:, 1:4] / oagg[:, :1])[ocell] + origin
        # What later versions compare: count and absolute mean (the sums are origin-relative).
        self.agg = np.column_stack([c, mu + origin])
        return self

    def changed_since(self, old: "_Cells") -> np.ndarray:
        """Per cell of ``self``: True where its aggregated moments differ from the old ones."""
        order = np.argsort(old.codes)
        pos = np.minimum(np.searchsorted(old.codes[order], self.codes), max(len(old.codes) - 1, 0))
        if len(old.codes) == 0:
            return np.ones(len(self.codes), dtype=bool)
        match = old.codes[order][pos] == self.codes
        src = order[pos]
        same = match & np.all(np.isclose(self.agg[:, :4], old.agg[src][:, :4], rtol=0, atol=1e-9), axis=1)
        same &= np.all(np.isclose(self.agg_nn.reshape(-1, 9), old.agg_nn[src].reshape(-1, 9), rtol=0, atol=1e-9), axis=1)
        same &= np.all(np.isclose(self.agg_cov.reshape(-1, 9), old.agg_cov[src].reshape(-1, 9), rtol=0, atol=1e-12), axis=1)
        return ~same


def _cell_moments(p: np.ndarray, normals: np.ndarray, size: float, with_normals: bool):
    keys = np.floor(p / size).astype(np.int64) + _BIAS
    codes = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    ucodes, inverse = np.unique(codes, return_inverse=True)
    cols = [np.ones(len(p)), p, np.einsum("ni,nj->nij", p, p).reshape(-1, 9)]
    if with_normals:
        cols.append(np.einsum("ni,nj->nij", normals, normals).reshape(-1, 9))
    feats = np.column_stack(cols)
    mom = np.zeros((len(ucodes), feats.shape[1]))
    np.add.at(mom, inverse, feats)
    return ucodes, inverse, mom


def _neighbour_sum(means: np.ndarray, mom: np.ndarray, radius: float, sigma: float = 0.0) -> np.ndarray:
    tree = cKDTree(means)
    pairs = tree.sparse_distance_matrix(tree, radius, output_type="ndarray")
    w = np.exp(-0.5 * (pairs["v"] / sigma) ** 2) if sigma > 0 else np.ones(len(pairs))
    adj = scipy.sparse.csr_matrix((w, (pairs["i"], pairs["j"])), shape=(len(means),) * 2)
    return np.asarray(adj @ mom)


def _pair_covariance(row: np.ndarray, d: np.ndarray, count: np.ndarray, m: int) -> np.ndarray:
    s1 = np.stack([np.bincount(row, weights=d[:, a], minlength=m) for a in range(3)], axis=1)
    s2 = np.empty((m, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            s2[:, a, b] = s2[:, b, a] = np.bincount(row, weights=d[:, a] * d[:, b], minlength=m)
    c = np.maximum(count, 1.0)
    mu = s1 / c[:, None]
    return s2 / c[:, None, None] - np.einsum("ni,nj->nij", mu, mu)


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to each row of ``n``."""
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return t1, t2


def _check_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PlannerInputError(f"traversable centroids must be (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise PlannerInputError("traversable centroids hold NaN or inf")
    return pts
