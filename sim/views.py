"""Pictures for people: colourised depth and labels, an overview render, top and side plots."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from common.labels import LABEL_OBSTACLE, LABEL_TRAVERSABLE
from common.se3 import make_T

from .camera import D405Camera
from .frames import normalize
from .plant import Plant
from .scene import make_scene

LABEL_BGR = np.array([[0, 0, 0], [60, 190, 40], [40, 40, 220], [140, 140, 140]], np.uint8)
LABEL_RGB = LABEL_BGR[:, ::-1]


def colorize_depth(depth: np.ndarray, depth_scale: float, max_m: float = 0.5) -> np.ndarray:
    """BGR image, jet from near (blue) to far (red), black where invalid."""
    d = depth.astype(np.float32) / depth_scale
    img = cv2.applyColorMap(np.clip(d / max_m * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET)
    img[depth == 0] = 0
    return img


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    return LABEL_BGR[np.clip(labels, 0, 3)]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera for an OpenCV camera at ``eye`` looking at ``target``."""
    z = normalize(np.asarray(target, float) - np.asarray(eye, float))
    x = normalize(np.cross(z, np.asarray(up, float)))
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], 1), np.asarray(eye, float))


def overview(plant: Plant, azimuth_deg: float = 30.0) -> np.ndarray:
    """An RGB (BGR order) view of the whole plant from outside, no room."""
    cam = D405Camera(1280, 720, noise=False)
    lo, hi = plant.bounds()
    c = (lo + hi) / 2
    h = float(hi[2] - lo[2])
    dist = 0.62 * h / np.tan(np.radians(29)) + 0.3
    a = np.radians(azimuth_deg)
    eye = c + np.array([dist * np.cos(a), dist * np.sin(a), 0.1 * h])
    r = cam.render(make_scene(plant, None), look_at(eye, c))
    return r.rgb[:, :, ::-1]


def plan_plots(plant: Plant, path, n: int = 60000, seed: int = 0) -> None:
    """Top (X-Y) and side (X-Z) scatter plots of the ground truth, coloured by label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts, lab = plant.sample_surface(n, seed, labels=(LABEL_TRAVERSABLE, LABEL_OBSTACLE))
    fig, ax = plt.subplots(1, 2, figsize=(11, 6))
    col = LABEL_RGB[lab] / 255.0
    order = np.argsort(pts[:, 2])
    ax[0].scatter(pts[order, 0] * 100, pts[order, 1] * 100, s=0.3, c=col[order])
    ax[0].set(xlabel="X (cm)", ylabel="Y (cm)", title="Top-down X-Y", aspect="equal")
    order = np.argsort(pts[:, 1])
    ax[1].scatter(pts[order, 0] * 100, pts[order, 2] * 100, s=0.3, c=col[order])
    if plant.skeleton is not None:
        for seg in plant.skeleton.segments:
            ax[1].plot(seg.points[:, 0] * 100, seg.points[:, 2] * 100, "k-", lw=0.6)
            ax[0].plot(seg.points[:, 0] * 100, seg.points[:, 1] * 100, "k-", lw=0.6)
    ax[1].set(xlabel="X (cm)", ylabel="Z (cm)", title="Side X-Z", aspect="equal")
    fig.suptitle(f"{plant.name} (seed {plant.seed}): green traversable, red obstacle; "
                 f"height {plant.height_m:.3f} m")
    fig.tight_layout()
    fig.savefig(str(path), dpi=110)
    plt.close(fig)


def write_frame_images(out: Path, tag: str, frame) -> list[Path]:
    paths = [out / f"rgb_{tag}.png", out / f"depth_{tag}.png", out / f"depth_color_{tag}.png",
             out / f"labels_{tag}.png"]
    cv2.imwrite(str(paths[0]), frame.rgb[:, :, ::-1])
    cv2.imwrite(str(paths[1]), frame.depth)
    cv2.imwrite(str(paths[2]), colorize_depth(frame.depth, frame.depth_scale))
    cv2.imwrite(str(paths[3]), colorize_labels(frame.labels))
    return paths
