"""Frame-to-model registration: robust Gauss-Newton on point-to-plane or GICP residuals.

The source is a camera-frame cloud, the target a ``Model`` (world-frame points with normals and
covariances and a k-d tree). The pose is updated on the right, ``T <- T exp(delta)``, so the
Jacobians use camera-frame lever arms and the prior and the degeneracy test live in the camera
frame, where "along the stem" and "about the stem" are the same directions from frame to frame.

Each step minimises  sum_i rho(r_i) / sigma^2 + e_prior^T L e_prior,  rho Geman-McClure, where
the prior ``e_prior = log(T_pred^-1 T)`` ties the pose to the constant-velocity prediction. The
prior is weak (centimetres) against thousands of millimetre residuals, so it only decides the
directions the geometry leaves unconstrained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp

from services.slam.config import RegistrationConfig
from common.se3 import se3_exp, se3_log, inv


class Model:
    """A registration target: world-frame points, their normals and covariances, a k-d tree."""

    def __init__(self, points: np.ndarray, normal_neighbours: int = 10, num_threads: int = 2,
                 with_covariances: bool = True) -> None:
        points = np.ascontiguousarray(points, dtype=np.float64)
        self.points = points
        if len(points) >= 5:
            cloud = small_gicp.PointCloud(points)
            tree = small_gicp.KdTree(cloud, num_threads=num_threads)
            small_gicp.estimate_normals_covariances(cloud, tree, num_neighbors=normal_neighbours,
                                                    num_threads=num_threads)
            self.normals = np.asarray(cloud.normals())[:, :3].copy()
            self.covs = np.asarray(cloud.covs())[:, :3, :3].copy() if with_covariances else None
        else:
            self.normals = np.zeros_like(points)
            self.covs = None
        # Points whose neighbourhood was too small get a zero normal: never match them.
        self.valid = np.linalg.norm(self.normals, axis=1) > 0.5
        self.tree = small_gicp.KdTree(points, num_threads=num_threads) if len(points) else None
        self.num_threads = num_threads

    def nearest(self, query: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest model point of each query point and a mask of the usable ones
        (within ``gate`` and with a valid normal)."""
        idx, sq = self.tree.batch_nearest_neighbor_search(query, num_threads=self.num_threads)
        idx = np.asarray(idx, dtype=np.int64)
        ok = (np.asarray(sq) <= gate * gate) & (idx >= 0) & (idx < len(self.points))
        ok[ok] = self.valid[idx[ok]]
        return idx, ok

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class RegistrationResult:
    T: np.ndarray  # world-from-source (T_world_camera)
    inliers: int
    inlier_ratio: float
    residual: float  # robust RMS of inlier residuals (m)
    min_eigenvalue: float  # smallest eigenvalue of the normalised point-to-plane Hessian
    iterations: int
    converged: bool


def geman_mcclure_weights(r: np.ndarray, k: float) -> np.ndarray:
    """IRLS weights of the Geman-McClure kernel rho(r) = r^2 / (k^2 + r^2) (times k^2 / 2)."""
    s = k * k / (k * k + r * r)
    return s * s


def source_covariances(points: np.ndarray, neighbours: int = 10, num_threads: int = 2) -> np.ndarray:
    """Per-point 3x3 covariances of a cloud (for GICP sources)."""
    cloud = small_gicp.PointCloud(np.ascontiguousarray(points))
    small_gicp.estimate_covariances(cloud, num_neighbors=neighbours, num_threads=num_threads)
    return np.asarray(cloud.covs())[:, :3, :3].copy()


def noise_scale(source: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """Per source point, its depth noise relative to ``point_sigma_m``: ``max(1, (z / z_ref)^2)``
    with ``z_ref = noise_ref_depth_m`` (all ones when 0). Stereo (and structured-light) depth
    error grows with z^2, so a wall at 40 cm is 4x noisier than a stem at 20 cm; weighting every
    residual alike lets the many far, noisy points decide the pose, and their spatially
    correlated noise (a wavy plane) tilts it."""
    z_ref = config.noise_ref_depth_m
    if z_ref <= 0 or len(source) == 0:
        return np.ones(len(source))
    return np.maximum(1.0, (source[:, 2] / z_ref) ** 2)


def register(source: np.ndarray, model: Model, T_init: np.ndarray, config: RegistrationConfig,
             T_prior: np.ndarray | None = None, max_correspondence_m: float | None = None,
             source_covs: np.ndarray | None = None, max_iterations: int | None = None,
             ) -> RegistrationResult:
    """Align camera-frame ``source`` (Nx3) to ``model`` starting at ``T_init``.

    ``T_prior`` (defaults to ``T_init``) is the motion-prior mean; large config sigmas switch the
    prior off in effect. ``max_correspondence_m`` overrides the config gate (the relocaliser and
    the loop verifier run coarse-to-fine).
    """
    gate = config.max_correspondence_m if max_correspondence_m is None else max_correspondence_m
    iters = config.max_iterations if max_iterations is None else max_iterations
    T = T_init.copy()
    T_prior = T_init if T_prior is None else T_prior
    T_prior_inv = inv(T_prior)
    n = len(source)
    if n == 0 or model.tree is None or len(model) < 5:
        return RegistrationResult(T, 0, 0.0, float("inf"), 0.0, 0, False)
    gicp = config.method == "gicp" and model.covs is not None
    if gicp and source_covs is None:
        source_covs = source_covariances(source, config.normal_neighbours, config.num_threads)
    info_prior = np.diag([1.0 / config.prior_sigma_translation_m**2] * 3
                         + [1.0 / config.prior_sigma_rotation_rad**2] * 3)
    inv_var = 1.0 / config.point_sigma_m**2
    k = config.kernel_m
    scale = noise_scale(source, config)
    converged = False
    it = 0
    for it in range(1, iters + 1):
        R, t = T[:3, :3], T[:3, 3]
        pw = source @ R.T + t
        idx, ok = model.nearest(pw, gate)
        if ok.sum() < 6:
            return RegistrationResult(T, int(ok.sum()), ok.mean(), float("inf"), 0.0, it, False)
        sel = np.nonzero(ok)[0]
        ps, q = source[sel], model.points[idx[sel]]
        diff = pw[sel] - q  # world-frame
        if gicp:
            H, g = _gicp_system(ps, diff, R, source_covs[sel], model.covs[idx[sel]], k)
        else:
            nw = model.normals[idx[sel]]
            nc = nw @ R  # normals in the camera frame (R^T n, row-wise)
            r = np.einsum("ij,ij->i", diff, nw)
            s_i = scale[sel]
            w = geman_mcclure_weights(r / s_i, k) / (s_i * s_i)
            J = np.hstack([nc, np.cross(ps, nc)])
            Jw = J * w[:, None]
            H = (Jw.T @ J) * inv_var
            g = (Jw.T @ r) * inv_var
            if config.degenerate_floor > 0:
                H, g = discount_degenerate(H, g, ps, w, inv_var, config.degenerate_floor)
        e_prior = se3_log(T_prior_inv @ T)
        H = H + info_prior
        g = g + info_prior @ e_prior
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        T = T @ se3_exp(delta)
        if (np.linalg.norm(delta[:3]) < config.converge_translation_m
                and np.linalg.norm(delta[3:]) < config.converge_rotation_rad):
            converged = True
            break
    return evaluate(source, model, T, config, gate, iterations=it, converged=converged)


def discount_degenerate(H: np.ndarray, g: np.ndarray, points: np.ndarray, w: np.ndarray,
                        inv_var: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """The data's normal equations (``H = sum w J^T J inv_var``, ``g`` likewise) with each
    direction's information cut by the part that normal noise alone gives (``floor``, per unit
    weight, in ``degeneracy``'s normalised units).

    A bare cylinder has no information along or about its axis, but noisy normals fake some
    (~0.002 per point), and thousands of points of it outweigh the motion prior: the slide then
    follows the noise and sticks to the map. In the normalised eigenbasis (translation of the
    weighted centroid, rotation times the RMS spread) each direction's information and gradient
    are scaled by ``max(0, 1 - floor / eigenvalue)``: at the noise floor the prior alone decides;
    well-observed directions (eigenvalues 10-100x the floor) keep nearly all their data."""
    norm = float(np.sum(w)) * inv_var
    if norm <= 0:
        return H, g
    c = (points * w[:, None]).sum(axis=0) * inv_var / norm
    d = points - c
    L = max(float(np.sqrt(np.sum(w * np.sum(d * d, axis=1)) * inv_var / norm)), 1e-9)
    # delta_n = A delta: the centroid's translation (v + w x c) and the rotation times L
    A = np.eye(6)
    A[:3, 3:] = np.array([[0.0, c[2], -c[1]], [-c[2], 0.0, c[0]], [c[1], -c[0], 0.0]])
    A[3:, 3:] *= L
    A_inv = np.linalg.inv(A)
    lam, U = np.linalg.eigh(A_inv.T @ H @ A_inv)
    f = np.clip(1.0 - floor * norm / np.maximum(lam, 1e-300), 0.0, 1.0)
    Hn = (U * (lam * f)) @ U.T
    gn = U @ (f * (U.T @ (A_inv.T @ g)))
    return A.T @ Hn @ A, A.T @ gn


def _gicp_system(ps: np.ndarray, diff: np.ndarray, R: np.ndarray, cs: np.ndarray, cq: np.ndarray,
                 k: float) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations of robust GICP: residual d = R p + t - q, weight (Cq + R Cs R^T)^-1."""
    C = cq + R @ cs @ R.T + np.eye(3) * 1e-8
    M = np.linalg.inv(C)
    # Mahalanobis distance, mapped onto a length with the smallest covariance scale so the
    # Geman-McClure scale ``k`` keeps its meaning in metres.
    m2 = np.einsum("ni,nij,nj->n", diff, M, diff)
    scale = np.maximum(np.linalg.eigvalsh(C)[:, 0], 1e-12)
    w = geman_mcclure_weights(np.sqrt(m2 * scale), k)
    # d(diff)/d(delta) = R [I, -[p]x]  (right perturbation)
    J = np.zeros((len(ps), 3, 6))
    J[:, :, :3] = R
    px = np.zeros((len(ps), 3, 3))
    px[:, 0, 1], px[:, 0, 2] = -ps[:, 2], ps[:, 1]
    px[:, 1, 0], px[:, 1, 2] = ps[:, 2], -ps[:, 0]
    px[:, 2, 0], px[:, 2, 1] = -ps[:, 1], ps[:, 0]
    J[:, :, 3:] = -R @ px
    MJ = M @ J
    H = np.einsum("n,nki,nkj->ij", w, J, MJ)
    g = np.einsum("n,nki,nk->i", w, MJ, diff)
    return H, g


def evaluate(source: np.ndarray, model: Model, T: np.ndarray, config: RegistrationConfig,
             gate: float, iterations: int = 0, converged: bool = True) -> RegistrationResult:
    """Quality figures of ``T``: inliers, robust residual, degeneracy of the geometry."""
    n = len(source)
    R, t = T[:3, :3], T[:3, 3]
    pw = source @ R.T + t
    idx, ok = model.nearest(pw, gate)
    sel = np.nonzero(ok)[0]
    if len(sel) < 6:
        return RegistrationResult(T, len(sel), len(sel) / max(n, 1), float("inf"), 0.0,
                                  iterations, False)
    nw = model.normals[idx[sel]]
    # residuals in units of the noise at the reference depth (``noise_scale``)
    r = np.einsum("ij,ij->i", pw[sel] - model.points[idx[sel]], nw) / noise_scale(source[sel], config)
    w = geman_mcclure_weights(r, config.kernel_m)
    residual = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w), 1e-12)))
    # Inliers: correspondences whose residual is within the kernel's influence.
    inl = np.abs(r) < 2.0 * config.kernel_m
    ps = source[sel][inl]
    return RegistrationResult(T, int(inl.sum()), float(inl.sum()) / n, residual,
                              degeneracy(ps, (nw @ R)[inl]), iterations, converged)


def degeneracy(points: np.ndarray, normals: np.ndarray) -> float:
    """Smallest eigenvalue of the normalised point-to-plane Hessian of a cloud (camera frame).

    Rows are ``[n, (p - c) x n / L]`` with ``c`` the centroid and ``L`` the RMS distance from it,
    so translation and rotation are both dimensionless, and the Hessian is averaged over the
    points: the result is the information per point in the worst-observed direction of motion.
    A plane scores 0 (three free directions), a bare cylinder 0 (slide along, spin about its
    axis; ~0.002 with D405-like normal noise), a box corner with a ball ~0.08, plant views
    0.05-0.2.
    """
    if len(points) < 6:
        return 0.0
    c = points.mean(axis=0)
    p = points - c
    L = max(float(np.sqrt(np.mean(np.sum(p * p, axis=1)))), 1e-9)
    J = np.hstack([normals, np.cross(p, normals) / L])
    H = J.T @ J / len(points)
    return float(np.linalg.eigvalsh(H)[0])
