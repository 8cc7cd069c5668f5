"""Per-class intersection over union against ground-truth label ids."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.semantics.segmenter.vocabulary import GT_NAMES


@dataclass
class IoUAccumulator:
    """Sums intersections and unions over many frames, so the score weights pixels, not frames.

    ``add`` takes predicted and true ground-truth ids (0 none, 1 traversable, 2 obstacle,
    3 other). A pixel the truth calls none and the prediction calls a class counts against
    that class; so does a true class pixel left unlabelled.
    """

    inter: dict[int, int] = field(default_factory=lambda: {k: 0 for k in GT_NAMES})
    union: dict[int, int] = field(default_factory=lambda: {k: 0 for k in GT_NAMES})

    def add(self, pred: np.ndarray, truth: np.ndarray, where: np.ndarray | None = None) -> None:
        """Count one image pair; ``where`` (boolean HxW) limits the count to those pixels."""
        if pred.shape != truth.shape:
            raise ValueError(f"prediction {pred.shape} and truth {truth.shape} differ")
        if where is not None and where.shape != pred.shape:
            raise ValueError(f"mask {where.shape} and prediction {pred.shape} differ")
        for k in GT_NAMES:
            p, t = pred == k, truth == k
            if where is not None:
                p, t = p & where, t & where
            self.inter[k] += int(np.count_nonzero(p & t))
            self.union[k] += int(np.count_nonzero(p | t))

    def iou(self) -> dict[str, float]:
        """IoU per class name (NaN for a class absent from both truth and prediction)."""
        return {name: (self.inter[k] / self.union[k] if self.union[k] else float("nan"))
                for k, name in GT_NAMES.items()}


def per_class_iou(pred: np.ndarray, truth: np.ndarray, where: np.ndarray | None = None) -> dict[str, float]:
    """IoU per class of one image pair (over the pixels of ``where`` when given)."""
    acc = IoUAccumulator()
    acc.add(pred, truth, where)
    return acc.iou()


def valid_depth(depth_m: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """Pixels with a usable depth (finite, > 0): the only pixels the mapper fuses, so the IoU
    over them is what reaches the map. Without a depth image, no pixel."""
    if depth_m is None:
        return np.zeros(shape, bool)
    d = np.asarray(depth_m, dtype=np.float64)
    return np.isfinite(d) & (d > 0)
