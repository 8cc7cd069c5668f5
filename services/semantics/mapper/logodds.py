"""The Bayesian log-odds vector update of a semantic OcTree (Asgharivaskasi & Atanasov, T-RO 2023).

Each voxel holds ``h`` in R^K: ``h_k = log p(class k) / p(free)``, free being the reference class
(``h_free = 0``). With an inverse sensor model that gives the hit class the log-odds ``psi`` and
every other class ``phi`` (``psi > 0 > phi``), Bayes' rule in log-odds form is a sum:

- a ray ending in the voxel with class k (a hit): ``h_k += psi``, ``h_j += phi`` for j != k;
- a ray passing through the voxel (free):          ``h_j += phi`` for every j;

then each component is clamped to ``[clamp_min, clamp_max]`` (OctoMap's clamping policy, which
keeps the map responsive). The class probabilities are the softmax of ``[0, h_1, .., h_K]``.
"""

from __future__ import annotations

import numpy as np

from common.map_replica import decide  # noqa: F401  (one class decision for the map and its replicas)

FREE = -1  # observation code: a pass-through (no class)
NONE = -2  # observation code: no observation


def update_vectors(h: np.ndarray, obs: np.ndarray, psi: float, phi: float, lo: float, hi: float) -> np.ndarray:
    """New log-odds (N, K) after one observation per voxel.

    ``obs``: per voxel the hit class 0..K-1, ``FREE`` for a pass-through, ``NONE`` for nothing
    (the row is returned unchanged, even if outside the clamp range).
    """
    h = np.asarray(h, np.float32)
    obs = np.asarray(obs)
    k = h.shape[1]
    add = np.repeat(np.where(obs >= FREE, np.float32(phi), np.float32(0.0)).astype(np.float32)[:, None], k, axis=1)
    hit = obs >= 0
    add[hit, obs[hit]] = np.float32(psi)
    out = h + add
    np.clip(out, np.float32(lo), np.float32(hi), out=out)
    return np.where((obs == NONE)[:, None], h, out) if (obs == NONE).any() else out


def probabilities(h: np.ndarray) -> np.ndarray:
    """Softmax over ``[free, class 1..K]``: (N, K+1), column 0 is p(free)."""
    h = np.asarray(h, np.float64)
    z = np.concatenate([np.zeros((h.shape[0], 1)), h], axis=1)
    z -= z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


