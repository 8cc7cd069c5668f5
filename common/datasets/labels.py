"""Ground-truth label folders (``labels/`` and ``confidence/``) and the ``Labels`` message built
from their ids."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from common.datasets.format import DatasetError
from common.datasets.images import read_confidence_png, read_label_png
from common.messages import NO_LABEL, Frame, Labels


# -- label folders ---------------------------------------------------------------------------------
#: class names of a ``Labels`` message built from ground-truth ids (index = id): ``trunk`` and
#: ``leaves`` are the names the mapper's default class map knows, "other" it ignores.
GT_CLASSES = ("none", "trunk", "leaves", "other")


def labels_from_ids(seq: int, stamp_ns: int, ids: np.ndarray, confidence: Optional[np.ndarray] = None,
                    backend: str = "labels") -> Labels:
    """A ``Labels`` message from a ground-truth id image (a ``labels/`` PNG): 0 becomes no label,
    confidence 1 unless given (a ``confidence/`` PNG)."""
    ids = np.asarray(ids, np.uint8)
    index = ids.copy()
    index[ids == 0] = NO_LABEL
    conf = np.ones(ids.shape, np.float32) if confidence is None else np.asarray(confidence, np.float32)
    conf = np.where(ids == 0, np.float32(0), conf).astype(np.float32)
    return Labels(seq=seq, stamp_ns=stamp_ns, classes=list(GT_CLASSES), index=index, confidence=conf,
                  backend=backend)


class LabelFolder:
    """A folder of label PNGs named like the frames (``labels/``, or a data-set folder holding one),
    with the ``confidence/`` folder beside it when there is one."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_dir():
            raise DatasetError(f"label folder {str(p)!r} does not exist")
        if (p / "labels").is_dir():
            p = p / "labels"
        self.path = p
        conf = p.parent / "confidence"
        self.confidence = conf if conf.is_dir() else None
        self.count = len(list(p.glob("*.png")))
        if self.count == 0:
            raise DatasetError(f"label folder {p} holds no PNG files")

    def check(self, names: Iterable[str]) -> None:
        """Every frame name must have a label image ("mismatched counts" otherwise)."""
        names = list(names)
        absent = [n for n in names if not (self.path / f"{n}.png").is_file()]
        if absent:
            raise DatasetError(f"{self.path} has {self.count} label PNGs for {len(names)} frames; {len(absent)} "
                               f"missing, first {absent[0]}.png (labels are named like the frames)")

    def ids(self, name: str, shape: tuple[int, int]) -> np.ndarray:
        f = self.path / f"{name}.png"
        if not f.is_file():
            raise DatasetError(f"{f} is missing (labels are named like the frames)")
        lab = read_label_png(f)
        if lab.shape != tuple(shape):
            raise DatasetError(f"{f} is {lab.shape[1]}x{lab.shape[0]}, its frame {shape[1]}x{shape[0]}")
        return lab

    def conf(self, name: str, shape: tuple[int, int]) -> Optional[np.ndarray]:
        if self.confidence is None or not (self.confidence / f"{name}.png").is_file():
            return None
        c = read_confidence_png(self.confidence / f"{name}.png")
        if c.shape != tuple(shape):
            raise DatasetError(f"{self.confidence / name}.png is {c.shape[1]}x{c.shape[0]}, its frame "
                               f"{shape[1]}x{shape[0]}")
        return c

    def labels(self, frame: Frame, name: str) -> Labels:
        shape = frame.depth.shape
        return labels_from_ids(frame.seq, frame.stamp_ns, self.ids(name, shape), self.conf(name, shape))
