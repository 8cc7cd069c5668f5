"""Multi-scale covariance features of the back-projected depth image.

For each valid pixel the depth is back-projected to a 3-D point; the cloud is voxel-downsampled
at each scale (voxel = ``voxel_fraction`` x radius, so every scale has about the same number of
neighbours per point and the surface is sampled uniformly, not with the perspective's bias
towards near surfaces); the neighbours of each voxel centroid within the radius give a 3x3
covariance, from which the classic dimensionality features follow (Demantke et al. 2011,
Weinmann et al. 2015), with eigenvalues l1 >= l2 >= l3:

- linearity  (l1 - l2) / l1: high on a stem once the ball is wider than the stem,
- planarity  (l2 - l3) / l1: high inside a leaf blade at every scale,
- scattering l3 / l1: the curvature of a stem's visible half-cylinder, and noise,

plus the **sag**: how far the centroid of the ball of radius r lies behind the centroid of the
ball of radius r/2, along the surface normal (oriented towards the camera). Within a ball of
radius r < R the centroid of a cylinder of radius R seen side-on sags by about r^2 / (8 R)
below its apex, so the difference of the two centroids is (3/4) r^2 / (8 R) and
``curvature = 8 sag / (0.75 r^2)`` estimates 1/R of a stem; on a leaf blade, even at its edge,
it is ~0. Comparing two averages rather than a point with an average keeps the depth noise of
single pixels out of it. Radii are tied to the stems the robot climbs (7-33 mm diameter, so
radii 3.5-16.5 mm).

All sums over neighbours are ``np.bincount`` over the neighbour pairs that scipy's k-d tree
finds (one query per scale; the half-radius pairs are a subset), so nothing loops over points
in Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.semantics.segmenter.base import CameraIntrinsics


def back_project(depth_m: np.ndarray, intrinsics: CameraIntrinsics, valid: np.ndarray) -> np.ndarray:
    """Camera-frame points (N x 3, OpenCV axes) of the pixels where ``valid`` is True, row-major."""
    v, u = np.nonzero(valid)
    z = depth_m[v, u].astype(np.float64)
    x = (u - float(intrinsics.cx)) * z / float(intrinsics.fx)
    y = (v - float(intrinsics.cy)) * z / float(intrinsics.fy)
    return np.stack([x, y, z], axis=1)


def voxel_centroids(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids of the occupied voxels, the voxel of each point, and points per voxel."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]   # one int64 key per voxel
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack([np.bincount(inverse, weights=points[:, k], minlength=counts.size) for k in range(3)], 1)
    return sums / counts[:, None], inverse, counts


def neighbour_pairs(centroids: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i < j, of centroids closer than ``radius`` (scipy's k-d tree)."""
    pairs = cKDTree(centroids).query_pairs(radius, output_type="ndarray")
    return pairs[:, 0], pairs[:, 1]


def neighbour_sums(values: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """For each centroid, the sum of ``values`` (M x k) over itself and its neighbours."""
    m = len(values)
    out = values.astype(np.float64).copy()
    for k in range(values.shape[1]):
        out[:, k] += np.bincount(i, weights=values[j, k], minlength=m) + np.bincount(j, weights=values[i, k], minlength=m)
    return out


@dataclass(frozen=True)
class ScaleFeatures:
    """Features of every input point at one radius (arrays of length N)."""

    radius: float
    linearity: np.ndarray
    planarity: np.ndarray
    scattering: np.ndarray
    curvature: np.ndarray   # 8 sag / (0.75 r^2) [1/m]; positive where the surface bulges towards the camera
    normal: np.ndarray      # N x 3 unit normals, oriented towards the camera
    axis: np.ndarray        # N x 3 unit first principal direction (a stem's axis)
    neighbours: np.ndarray  # voxel centroids in the ball (a support figure: few means unreliable)


def scale_features(points: np.ndarray, radius: float, voxel_fraction: float = 0.25) -> ScaleFeatures:
    """Covariance features of ``points`` (N x 3, metres) within balls of ``radius`` metres."""
    if len(points) == 0:
        z, z3 = np.zeros(0), np.zeros((0, 3))
        return ScaleFeatures(radius, z, z, z, z, z3, z3, z)
    c, inverse, _ = voxel_centroids(points, radius * voxel_fraction)
    origin = c.mean(axis=0)
    c = c - origin                                              # keeps the moments well conditioned
    i, j = neighbour_pairs(c, radius)
    close = np.einsum("ij,ij->i", c[i] - c[j], c[i] - c[j]) < (0.5 * radius) ** 2
    ones = np.ones((len(c), 1))
    outer = (c[:, :, None] * c[:, None, :]).reshape(-1, 9)
    sums = neighbour_sums(np.hstack([ones, c, outer]), i, j)    # count, sum, sum of outer products
    half = neighbour_sums(np.hstack([ones, c]), i[close], j[close])
    n = sums[:, 0]
    mean = sums[:, 1:4] / n[:, None]
    mean_half = half[:, 1:4] / half[:, :1]
    cov = sums[:, 4:].reshape(-1, 3, 3) / n[:, None, None] - mean[:, :, None] * mean[:, None, :]
    evals, evecs = np.linalg.eigh(cov)                          # ascending
    evals = np.clip(evals, 0.0, None)
    l3, l2, l1 = evals[:, 0], evals[:, 1], evals[:, 2]
    l1s = np.where(l1 > 0, l1, 1.0)
    normal = evecs[:, :, 0]
    normal = normal * np.where(np.einsum("ij,ij->i", normal, c + origin) > 0, -1.0, 1.0)[:, None]  # towards camera
    sag = -np.einsum("ij,ij->i", normal, mean - mean_half)
    single = n < 3
    lin = np.where(single, 0.0, (l1 - l2) / l1s)
    pla = np.where(single, 0.0, (l2 - l3) / l1s)
    sca = np.where(single, 0.0, l3 / l1s)
    curv = np.where(single, 0.0, 8.0 * sag / (0.75 * radius**2))
    return ScaleFeatures(radius=radius, linearity=lin[inverse], planarity=pla[inverse],
                         scattering=sca[inverse], curvature=curv[inverse], normal=normal[inverse],
                         axis=evecs[:, :, 2][inverse], neighbours=n[inverse])


def multiscale_features(points: np.ndarray, radii: tuple[float, ...],
                        voxel_fraction: float = 0.25) -> list[ScaleFeatures]:
    """``scale_features`` at each radius (empty input gives empty arrays)."""
    return [scale_features(points, r, voxel_fraction) for r in radii]
