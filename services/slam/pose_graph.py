"""Pose-graph optimisation on SE(3) by sparse Gauss-Newton.

Nodes are keyframe poses ``T_world_kf``; an edge (i, j, Z, Omega) says ``T_i^-1 T_j`` was measured
as ``Z`` with information ``Omega`` (6x6, twist order [v, w]). The error of an edge is
``e = log(Z^-1 T_i^-1 T_j)`` and poses move on the right (``T <- T exp(delta)``), with the usual
first-order Jacobians ``de/d(delta_j) = I``, ``de/d(delta_i) = -Ad(T_j^-1 T_i)``. The first node is
held fixed (the world frame is the first keyframe). A few hundred keyframes solve in milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from common.se3 import inv, se3_exp, se3_log, skew


@dataclass(frozen=True)
class Edge:
    i: int
    j: int
    Z: np.ndarray  # measured T_i^-1 T_j
    information: np.ndarray  # 6x6


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of T for twists ordered [v, w]."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = skew(t) @ R
    A[3:, 3:] = R
    return A


def edge_error(poses: list[np.ndarray], e: Edge) -> np.ndarray:
    return se3_log(inv(e.Z) @ inv(poses[e.i]) @ poses[e.j])


def total_cost(poses: list[np.ndarray], edges: list[Edge]) -> float:
    c = 0.0
    for e in edges:
        r = edge_error(poses, e)
        c += float(r @ e.information @ r)
    return c


def optimise(poses: list[np.ndarray], edges: list[Edge], iterations: int = 10,
             fixed: int = 0, tolerance: float = 1e-10) -> list[np.ndarray]:
    """Return optimised copies of ``poses``; ``poses[fixed]`` does not move."""
    n = len(poses)
    poses = [p.copy() for p in poses]
    if n < 2 or not edges:
        return poses
    cost = total_cost(poses, edges)
    for _ in range(iterations):
        rows, cols, vals = [], [], []
        g = np.zeros(6 * n)

        def add(a: int, b: int, block: np.ndarray) -> None:
            r, c = np.meshgrid(np.arange(6 * a, 6 * a + 6), np.arange(6 * b, 6 * b + 6), indexing="ij")
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(block.ravel())

        for e in edges:
            r = edge_error(poses, e)
            Ji = -adjoint(inv(poses[e.j]) @ poses[e.i])
            Jj = np.eye(6)
            O = e.information
            add(e.i, e.i, Ji.T @ O @ Ji)
            add(e.i, e.j, Ji.T @ O @ Jj)
            add(e.j, e.i, Jj.T @ O @ Ji)
            add(e.j, e.j, Jj.T @ O @ Jj)
            g[6 * e.i:6 * e.i + 6] += Ji.T @ O @ r
            g[6 * e.j:6 * e.j + 6] += Jj.T @ O @ r
        # Gauge: pin the fixed node with a stiff prior.
        add(fixed, fixed, np.eye(6) * 1e12)
        H = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(6 * n, 6 * n))
        delta = spla.spsolve(H, -g)
        if not np.all(np.isfinite(delta)):
            break
        new = [poses[k] @ se3_exp(delta[6 * k:6 * k + 6]) for k in range(n)]
        new_cost = total_cost(new, edges)
        if new_cost > cost:  # Gauss-Newton overshot (large rotations): keep the better one
            break
        poses = new
        if cost - new_cost < tolerance * max(cost, 1.0):
            break
        cost = new_cost
    return poses
