"""The pest parts of an inspection report (issue 25 point 4): found pests against the truth by
kind, a gallery of one image crop per found pest, and a map picture of where they are.

No I/O: images come back as arrays (BGR, for ``cv2.imwrite``), the table as text lines, so the
mission report, a notebook or a test can use them alike. Crops come from the frame of each
pest's most confident view (``PestFusion.best_views``): the caller keeps those frames' RGB by seq.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np

from common.messages import PEST_CLASSES, PestEstimate
from services.semantics.detector.evaluate import Score, score_map
from services.semantics.detector.fusion import PestFusion

#: one BGR colour per class, for boxes, captions and map markers
KIND_BGR: dict[str, tuple[int, int, int]] = {"aphid": (60, 200, 60), "whitefly": (220, 170, 255),
                                             "beetle": (0, 210, 255), "caterpillar": (200, 90, 30)}


@dataclass(frozen=True)
class GalleryItem:
    """One found pest: its estimate, the seq of the frame shown and the crop (BGR)."""

    estimate: PestEstimate
    seq: int
    crop: np.ndarray


def crops(fusion: PestFusion, frames_rgb: Mapping[int, np.ndarray], size: int = 96,
          margin: float = 1.0) -> list[GalleryItem]:
    """A ``size`` x ``size`` crop per reported pest round its best view's box (the box plus
    ``margin`` times its size on each side, at least 24 px), box drawn; pests whose frame is not
    in ``frames_rgb`` are left out."""
    import cv2

    best = fusion.best_views()
    out = []
    for est in fusion.estimates():
        ob = best.get(est.id)
        rgb = frames_rgb.get(ob.seq) if ob is not None else None
        if rgb is None:
            continue
        H, W = rgb.shape[:2]
        x0, y0, x1, y1 = ob.box
        half = max(12.0, 0.5 * max(x1 - x0, y1 - y0) * (1 + 2 * margin))
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        a0, b0 = int(max(0, np.floor(cx - half))), int(max(0, np.floor(cy - half)))
        a1, b1 = int(min(W, np.ceil(cx + half))), int(min(H, np.ceil(cy + half)))
        img = cv2.cvtColor(np.ascontiguousarray(rgb[b0:b1, a0:a1]), cv2.COLOR_RGB2BGR)
        s = size / max(a1 - a0, b1 - b0)
        img = cv2.resize(img, (max(1, round((a1 - a0) * s)), max(1, round((b1 - b0) * s))),
                         interpolation=cv2.INTER_NEAREST)
        cv2.rectangle(img, (int((x0 - a0) * s), int((y0 - b0) * s)), (int((x1 - a0) * s) - 1, int((y1 - b0) * s) - 1),
                      KIND_BGR.get(est.label, (0, 0, 255)), 1)
        tile = np.zeros((size, size, 3), np.uint8)
        tile[:img.shape[0], :img.shape[1]] = img
        out.append(GalleryItem(est, ob.seq, tile))
    return out


def gallery_image(items: list[GalleryItem], columns: int = 6) -> np.ndarray:
    """The crops in a grid, each captioned with its pest id, class and confidence."""
    import cv2

    if not items:
        return np.zeros((40, 320, 3), np.uint8)
    size = items[0].crop.shape[0]
    cap = 16
    rows = (len(items) + columns - 1) // columns
    out = np.zeros((rows * (size + cap), min(columns, len(items)) * size, 3), np.uint8)
    for i, it in enumerate(items):
        r, c = divmod(i, columns)
        y, x = r * (size + cap), c * size
        out[y:y + size, x:x + size] = it.crop
        cv2.putText(out, f"{it.estimate.id} {it.estimate.label[:5]} {it.estimate.confidence:.2f}",
                    (x + 2, y + size + 12), cv2.FONT_HERSHEY_PLAIN, 0.8,
                    KIND_BGR.get(it.estimate.label, (0, 0, 255)), 1)
    return out


def map_picture(estimates: Iterable[PestEstimate], plant_points: np.ndarray | None = None,
                px_per_m: float = 800.0, pad_m: float = 0.03) -> tuple[np.ndarray, dict[int, tuple[int, int]]]:
    """A side view (x right, z up) of the plant's points in grey and each pest as a numbered
    marker of its class's colour; returns the image (BGR) and each pest id's pixel."""
    import cv2

    ests = list(estimates)
    pts = [np.asarray(e.position, float)[None] for e in ests]
    if plant_points is not None and len(plant_points):
        pts.append(np.asarray(plant_points, float)[:, :3])
    allp = np.concatenate(pts) if pts else np.zeros((1, 3))
    lo, hi = allp.min(0) - pad_m, allp.max(0) + pad_m
    W = int(np.ceil((hi[0] - lo[0]) * px_per_m)) + 1
    H = int(np.ceil((hi[2] - lo[2]) * px_per_m)) + 1
    scale = min(1.0, 1600 / max(W, H))  # at most 1600 px a side
    f = px_per_m * scale
    W, H = max(int(np.ceil((hi[0] - lo[0]) * f)) + 1, 2), max(int(np.ceil((hi[2] - lo[2]) * f)) + 1, 2)
    img = np.full((H, W, 3), 255, np.uint8)

    def pix(p) -> tuple[int, int]:
        return int(round((p[0] - lo[0]) * f)), int(round((hi[2] - p[2]) * f))

    if plant_points is not None and len(plant_points):
        u = np.clip(((plant_points[:, 0] - lo[0]) * f).round().astype(int), 0, W - 1)
        v = np.clip(((hi[2] - plant_points[:, 2]) * f).round().astype(int), 0, H - 1)
        img[v, u] = (170, 170, 170)
    where = {}
    for e in ests:
        u, v = pix(e.position)
        col = KIND_BGR.get(e.label, (0, 0, 255))
        cv2.circle(img, (u, v), 6, col, -1)
        cv2.circle(img, (u, v), 6, (0, 0, 0), 1)
        cv2.putText(img, str(e.id), (u + 8, v + 4), cv2.FONT_HERSHEY_PLAIN, 0.9, (0, 0, 0), 1)
        where[e.id] = (u, v)
    return img, where


def score_lines(estimates, truth_pests, seen_ids: set[int], only_sides: tuple[str, ...] | None = None
                ) -> tuple[Score, list[str]]:
    """Found pests against the truth by kind (``evaluate.score_map``), as a score and a table:
    truth counts only pests seen in some frame (and, with ``only_sides``, on those sides, e.g.
    ``("under",)`` for the undersides' recall)."""
    truth = [p for p in truth_pests if only_sides is None or p.side in only_sides]
    seen = {i for i in seen_ids if any(p.id == i for p in truth)}
    ests = list(estimates)
    if only_sides is not None:  # an estimate on a pest of another side is neither right nor wrong
        others = [p for p in truth_pests if p.side not in only_sides]
        ests = [e for e in ests if not any(p.kind == e.label and np.linalg.norm(np.asarray(e.position) - p.position)
                                           <= p.extent_m + 0.01 for p in others)]
    sc = score_map(ests, truth, seen)
    lines = [f"{'kind':12s} {'found':>5s} {'seen':>5s} {'recall':>6s} {'estimates':>9s} {'precision':>9s}"]
    for kind in list(PEST_CLASSES) + ["all"]:
        k = sc.pooled() if kind == "all" else sc.kinds[kind]
        rec = "-" if k.truth == 0 else f"{k.recall:.2f}"
        pre = "-" if k.tp + k.fp == 0 else f"{k.precision:.2f}"
        lines.append(f"{kind:12s} {k.found:5d} {k.truth:5d} {rec:>6s} {k.tp + k.fp:9d} {pre:>9s}")
    return sc, lines
