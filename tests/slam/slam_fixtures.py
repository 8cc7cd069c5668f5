"""Synthetic geometry for the SLAM tests (plain shapes, not a simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
LIVINGROOM = REPO.parent / "shared" / "datasets" / "livingroom1_clean_micro"


def random_pose(rng: np.random.Generator, t_scale: float = 0.01, r_scale: float = 0.05) -> np.ndarray:
    from common.se3 import se3_exp

    return se3_exp(np.concatenate([rng.normal(0, t_scale, 3), rng.normal(0, r_scale, 3)]))


def plane_points(rng, n, origin, u, v, size):
    a = rng.uniform(-size, size, (n, 2))
    return np.asarray(origin) + a[:, :1] * np.asarray(u) + a[:, 1:] * np.asarray(v)


def corner_scene(rng: np.random.Generator, n: int = 3000, z: float = 0.25) -> np.ndarray:
    """Three orthogonal planes and a ball, 15-30 cm in front of a camera: well constrained."""
    pts = [
        plane_points(rng, n // 4, [0, 0, z + 0.05], [1, 0, 0], [0, 1, 0], 0.08),
        plane_points(rng, n // 4, [-0.08, 0, z], [0, 1, 0], [0, 0, 1], 0.05),
        plane_points(rng, n // 4, [0, 0.06, z], [1, 0, 0], [0, 0, 1], 0.05),
    ]
    d = rng.normal(size=(n // 4, 3))
    pts.append(np.array([0.03, -0.02, z - 0.03]) + 0.02 * d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.vstack(pts)


def cylinder_points(rng: np.random.Generator, n: int = 3000, radius: float = 0.01,
                    length: float = 0.2, z: float = 0.1) -> np.ndarray:
    """A bare stem: a cylinder along the camera's y axis, seen from the side."""
    a = rng.uniform(-np.pi / 2 - 1.0, -np.pi / 2 + 1.0, n)  # the half facing the camera
    y = rng.uniform(-length / 2, length / 2, n)
    return np.column_stack([radius * np.cos(a), y, z + radius * np.sin(a) + radius])


def livingroom_or_skip() -> Path:
    if not (LIVINGROOM / "depth").is_dir():
        pytest.skip(f"external sequence not found at {LIVINGROOM} (only on the project's machines; "
                    "see shared/datasets/README.md)")
    return LIVINGROOM


def pyramid_depth(width: int = 128, height: int = 96, scale: float = 10000.0,
                  shift_px: float = 0.0) -> np.ndarray:
    """Depth image of a four-sided pyramid pointing at the camera from 20-30 cm (every
    direction of motion is observable); ``shift_px`` slides its apex sideways."""
    v, u = np.mgrid[0:height, 0:width]
    z = 0.2 + 0.0012 * np.abs(u - width / 2 - shift_px) + 0.0015 * np.abs(v - height / 2)
    return np.round(z * scale).astype(np.uint16)
