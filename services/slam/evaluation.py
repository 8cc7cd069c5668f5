"""Trajectory accuracy: ATE after SE(3) alignment (Umeyama, no scale) and RPE.

- **ATE** (absolute trajectory error): associate estimate and ground truth by timestamp, find the
  rigid transform that best maps the estimated positions onto the true ones (Umeyama 1991,
  closed form), and report the RMSE (and mean, median, max) of the remaining position errors.
  This is evo's ``evo_ape tum gt est --align`` (translation part).
- **RPE** (relative pose error) over a fixed frame offset ``delta``: for the pairs
  (0, delta), (delta, 2 delta), ... of matched poses (evo's default, not all pairs) the
  error of the estimated relative motion against the true one, ``(Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``,
  reported as translation RMSE (m) and rotation RMSE (deg). evo's
  ``evo_rpe tum gt est --delta 1 --delta_unit f`` computes the same numbers
  (``tests/slam/test_evaluation.py`` checks both against evo).
- **Surface** (``surface_errors``): the one-way Chamfer distance of a reconstructed surface (points
  sampled on a mesh, carried into the ground truth's frame by ``alignment``, the ATE's Umeyama
  transform) to the ground-truth plant surface: mean, std, median and coverage, computed by the
  mapper evaluation's ``one_way_chamfer``. ``stembot slam eval --mesh M --surface-gt G`` reports it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from services.slam.backend import SlamError
from common.se3 import inv, rotation_angle


class EvaluationError(SlamError):
    """Trajectories cannot be compared (too few matching timestamps)."""


@dataclass(frozen=True)
class TrajectoryErrors:
    matched: int
    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_rmse_m: float
    rpe_rot_rmse_deg: float
    rpe_delta: int

    def as_dict(self) -> dict:
        return asdict(self)


def associate(est: list[tuple[int, np.ndarray]], gt: list[tuple[int, np.ndarray]],
              max_diff_ns: int = 10_000_000) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pairs (estimate, ground truth) whose stamps are within ``max_diff_ns`` (nearest, one to one)."""
    if not est or not gt:
        return []
    gt_t = np.array([s for s, _ in gt], dtype=np.int64)
    pairs = []
    used: set[int] = set()
    for s, T in est:
        j = int(np.searchsorted(gt_t, s))
        best = None
        for k in (j - 1, j):
            if 0 <= k < len(gt_t) and k not in used and abs(int(gt_t[k]) - s) <= max_diff_ns:
                if best is None or abs(int(gt_t[k]) - s) < abs(int(gt_t[best]) - s):
                    best = k
        if best is not None:
            used.add(best)
            pairs.append((T, gt[best][1]))
    return pairs


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """Rigid (or similarity) transform T, scale s minimising ||dst - (s R src + t)||^2 (Nx3 each)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (np.sum(xs * xs) / len(src))) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mu_d - s * R @ mu_s
    return T, s


def evaluate(est: list[tuple[int, np.ndarray]], gt: list[tuple[int, np.ndarray]],
             rpe_delta: int = 1, max_diff_ns: int = 10_000_000) -> TrajectoryErrors:
    """ATE and RPE of ``est`` against ``gt`` (lists of ``(stamp_ns, T_world_camera)``)."""
    pairs = associate(sorted(est, key=lambda p: p[0]), sorted(gt, key=lambda p: p[0]), max_diff_ns)
    if len(pairs) < 3:
        raise EvaluationError(f"only {len(pairs)} poses matched by timestamp; need at least 3")
    P = [p for p, _ in pairs]
    Q = [q for _, q in pairs]
    A, _ = umeyama(np.array([p[:3, 3] for p in P]), np.array([q[:3, 3] for q in Q]))
    err = np.array([np.linalg.norm((A @ p)[:3, 3] - q[:3, 3]) for p, q in zip(P, Q)])
    rt, rr = [], []
    for i in range(0, len(P) - rpe_delta, rpe_delta):  # evo's pairs: (0, d), (d, 2d), ...
        j = i + rpe_delta
        E = inv(inv(Q[i]) @ Q[j]) @ (inv(P[i]) @ P[j])
        rt.append(np.linalg.norm(E[:3, 3]))
        rr.append(rotation_angle(E))
    rt_a, rr_a = np.array(rt), np.array(rr)
    return TrajectoryErrors(
        matched=len(pairs),
        ate_rmse_m=float(np.sqrt(np.mean(err**2))),
        ate_mean_m=float(err.mean()),
        ate_median_m=float(np.median(err)),
        ate_max_m=float(err.max()),
        rpe_trans_rmse_m=float(np.sqrt(np.mean(rt_a**2))) if len(rt) else 0.0,
        rpe_rot_rmse_deg=float(np.degrees(np.sqrt(np.mean(rr_a**2)))) if len(rr) else 0.0,
        rpe_delta=rpe_delta,
    )


def alignment(est: list[tuple[int, np.ndarray]], gt: list[tuple[int, np.ndarray]],
              max_diff_ns: int = 10_000_000) -> np.ndarray:
    """The rigid transform (4x4) that maps the estimate's world frame onto the ground truth's:
    the ATE's Umeyama alignment, for carrying a map built in the estimate's frame (a mesh) into
    the ground truth's frame."""
    pairs = associate(sorted(est, key=lambda p: p[0]), sorted(gt, key=lambda p: p[0]), max_diff_ns)
    if len(pairs) < 3:
        raise EvaluationError(f"only {len(pairs)} poses matched by timestamp; need at least 3")
    A, _ = umeyama(np.array([p[:3, 3] for p, _ in pairs]), np.array([q[:3, 3] for _, q in pairs]))
    return A


@dataclass(frozen=True)
class SurfaceErrors:
    """One-way Chamfer distance of a reconstructed surface to the ground truth (paper Fig. 9's
    measure): for points sampled on the mesh, the distance to the nearest ground-truth plant
    surface point (stem and leaves). ``coverage``: the share of the plant's ground-truth points
    within ``coverage_mm`` of a mesh sample (a climb sees only part of the plant, so this is
    small; it is reported so that a tiny, accurate patch is not mistaken for a full map)."""

    samples: int
    mean_m: float
    std_m: float
    median_m: float
    coverage: float
    coverage_mm: float

    def as_dict(self) -> dict:
        return asdict(self)


def surface_errors(points: np.ndarray, gt_points: np.ndarray, gt_labels: np.ndarray | None = None,
                   coverage_mm: float = 5.0) -> SurfaceErrors:
    """One-way Chamfer from ``points`` (samples of the mesh, in the ground truth's frame) to the
    ground-truth surface; with ``gt_labels`` only plant points (labels 1 stem, 2 leaf) count.
    The distances are the mapper evaluation's ``one_way_chamfer`` (its "all" row)."""
    from services.semantics.mapper.evaluate import one_way_chamfer

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise EvaluationError("no surface points to compare")
    try:
        row = one_way_chamfer(pts, np.full(len(pts), "all", dtype=object), gt_points, gt_labels,
                              coverage_mm)[0]
    except ValueError as exc:  # empty ground truth
        raise EvaluationError(str(exc)) from None
    if not np.isfinite(row.mean_mm):
        raise EvaluationError("the ground truth has no plant points (labels 1, 2)")
    return SurfaceErrors(len(pts), row.mean_mm * 1e-3, row.std_mm * 1e-3, row.median_mm * 1e-3,
                         row.coverage, coverage_mm)
