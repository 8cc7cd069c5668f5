"""The segmenter on recordings and data-set folders: ``stembot segment``.

Each frame of the source (``common.datasets``: a data-set folder or an MCAP recording) goes
through the configured backend exactly as the node feeds it (``segment(frame.rgb,
frame.depth_m(), frame.intrinsics)``), and the result becomes the same ``Labels`` message the
node publishes. Written per frame, named like the frame (the depth image's name in a folder, the
capture time in seconds for a recording):

- ``OUT/labels/<name>.png``: 8-bit ground-truth ids (0 none, 1 traversable, 2 obstacle, 3 other),
  the folder format's ``labels/`` (so the output is ``--labels`` for ``stembot map build`` and
  ``--gt`` for another run);
- ``OUT/confidence/<name>.png``: 16-bit, confidence x 65535 (the mapper's gate reads it back);
- ``OUT/segment.json``: backend, frames, frames/s and, with ground truth, per-class IoU.

With ground truth (a ``labels/`` folder named like the frames) the per-class IoU pools pixels over
all frames (``metrics.IoUAccumulator``, as ``stembot segmenter eval``), twice: over all pixels, and
over the pixels with valid depth only (``iou_valid``), which are the ones the mapper fuses.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np

from common.datasets import LabelFolder, labels_from_ids, write_labels  # noqa: F401  (re-exported)
from common.messages import Frame, Labels
from services.semantics.segmenter.base import Segmenter, SegmenterError
from services.semantics.segmenter.metrics import IoUAccumulator, valid_depth
from services.semantics.segmenter.vocabulary import to_gt_ids

def label_frame(segmenter: Segmenter, frame: Frame) -> Labels:
    """The ``Labels`` message of one frame, as the node builds it (``SegmenterError`` passes up)."""
    res = segmenter.segment(frame.rgb, frame.depth_m(), frame.intrinsics)
    return Labels(seq=frame.seq, stamp_ns=frame.stamp_ns, classes=list(res.classes), index=res.index,
                  confidence=res.confidence, backend=segmenter.name)


@dataclass
class SegmentRun:
    """What ``segment_source`` did: frames, time in the backend, and IoU with ground truth."""

    backend: str
    frames: int = 0
    seconds: float = 0.0
    iou: dict[str, float] = field(default_factory=dict)
    #: the same IoU over the pixels with valid depth only: those that reach the map
    iou_valid: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        def r(v: float):
            return None if np.isnan(v) else round(v, 4)
        return {"backend": self.backend, "frames": self.frames, "fps": round(self.fps, 3),
                **{f"iou_{k}": r(v) for k, v in self.iou.items()},
                **{f"iou_valid_depth_{k}": r(v) for k, v in self.iou_valid.items()}}


def segment_source(segmenter: Segmenter, items: Iterable[tuple[str, Frame, Optional[np.ndarray]]],
                   out: Optional[Path] = None, gt: Optional[LabelFolder] = None,
                   step: Optional[Callable[[], None]] = None) -> SegmentRun:
    """Label ``(name, frame, _)`` items; write PNGs under ``out``; score against ``gt``."""
    run = SegmentRun(segmenter.name)
    acc = IoUAccumulator() if gt is not None else None
    acc_valid = IoUAccumulator() if gt is not None else None
    for name, frame, _ in items:
        t0 = time.perf_counter()
        try:
            labels = label_frame(segmenter, frame)
        except SegmenterError as exc:
            raise SegmenterError(f"frame {name}: {exc}") from None
        run.seconds += time.perf_counter() - t0
        ids = to_gt_ids(labels.classes, labels.index)
        if out is not None:
            write_labels(out / "labels", name, ids, labels.confidence, out / "confidence")
        if acc is not None and acc_valid is not None:
            truth = gt.ids(name, ids.shape)  # type: ignore[union-attr]
            acc.add(ids, truth)
            acc_valid.add(ids, truth, valid_depth(frame.depth_m(), ids.shape))
        run.frames += 1
        if step is not None:
            step()
    if acc is not None and acc_valid is not None:
        run.iou, run.iou_valid = acc.iou(), acc_valid.iou()
    if out is not None:
        (out / "segment.json").write_text(json.dumps(run.as_dict(), indent=2) + "\n")
    return run
