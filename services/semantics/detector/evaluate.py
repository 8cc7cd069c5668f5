"""Detections against the simulator's truth: per-frame boxes and fused 3D pests, by kind.

Shared by ``bench/detector.py``, the tests and (later) the inspection report. A detection is a
true positive when it overlaps a visible pest of its class (IoU >= ``min_iou``, or its centre in
that pest's box); one that overlaps a pest too small to count (fewer than ``min_pixels``) is
neither right nor wrong; every other detection is a false positive of its class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.messages import PEST_CLASSES


@dataclass
class KindScore:
    """Counts of one class: true positives, false positives, and truth items (found or not)."""

    tp: int = 0
    fp: int = 0
    truth: int = 0
    found: int = 0

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.found / self.truth if self.truth else float("nan")


@dataclass
class Score:
    """Per-class scores, and all classes pooled."""

    kinds: dict[str, KindScore] = field(default_factory=lambda: {k: KindScore() for k in PEST_CLASSES})

    def add(self, other: "Score") -> None:
        for k, s in other.kinds.items():
            t = self.kinds.setdefault(k, KindScore())
            t.tp += s.tp
            t.fp += s.fp
            t.truth += s.truth
            t.found += s.found

    def pooled(self) -> KindScore:
        out = KindScore()
        for s in self.kinds.values():
            out.tp += s.tp
            out.fp += s.fp
            out.truth += s.truth
            out.found += s.found
        return out


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _touches(det_box, truth_box, min_iou: float) -> bool:
    cx, cy = 0.5 * (det_box[0] + det_box[2]), 0.5 * (det_box[1] + det_box[3])
    inside = truth_box[0] - 1 <= cx <= truth_box[2] + 1 and truth_box[1] - 1 <= cy <= truth_box[3] + 1
    return inside or _iou(det_box, truth_box) >= min_iou


def score_frame(detections, views, min_pixels: int = 4, min_iou: float = 0.1) -> Score:
    """One frame: ``detections`` (label, box) against ``views`` (``sim.pests.PestView``)."""
    sc = Score()
    counted = [v for v in views if v.pixels >= min_pixels]
    for v in counted:
        sc.kinds[v.kind].truth += 1
    found: set[int] = set()
    for d in sorted(detections, key=lambda d: -d.confidence):
        box = tuple(float(x) for x in d.box)
        same = [v for v in views if v.kind == d.label and _touches(box, v.box, min_iou)]
        if any(v.pixels >= min_pixels for v in same):
            sc.kinds[d.label].tp += 1
            found.update(v.pest_id for v in same if v.pixels >= min_pixels)
        elif not same:
            sc.kinds[d.label].fp += 1
    for v in counted:
        if v.pest_id in found:
            sc.kinds[v.kind].found += 1
    return sc


def score_map(estimates, pests, seen_ids: set[int], tolerance_m: float = 0.01) -> Score:
    """Fused pests against the truth: an estimate is right when it lies within the extent of a
    true pest of its class plus ``tolerance_m``; a pest is found once however many estimates
    lie on it (the rest of them count as false positives: double counts). Only pests in
    ``seen_ids`` (visible in some frame) count as truth."""
    sc = Score()
    for p in pests:
        if p.id in seen_ids:
            sc.kinds[p.kind].truth += 1
    taken: set[int] = set()
    for e in sorted(estimates, key=lambda e: -e.confidence):
        pos = np.asarray(e.position, float)
        near = [p for p in pests if p.kind == e.label and
                np.linalg.norm(pos - p.position) <= p.extent_m + tolerance_m]
        if not near:
            sc.kinds[e.label].fp += 1
            continue
        best = min(near, key=lambda p: np.linalg.norm(pos - p.position))
        if best.id in taken:
            sc.kinds[e.label].fp += 1  # the same pest counted twice
            continue
        taken.add(best.id)
        sc.kinds[e.label].tp += 1
        if best.id in seen_ids:
            sc.kinds[best.kind].found += 1
    return sc
