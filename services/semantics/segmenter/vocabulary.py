"""Class vocabulary of the segmenter and its relation to the simulator's ground-truth label ids.

The vocabulary is the paper's closed CLIP vocabulary. Only ``trunk`` (traversable stem) and
``leaves`` (obstacle) reach the map; the other five exist to claim background pixels so they are
not mistaken for plant. Ground-truth ids are the stack's label ids (``common.labels``): no
surface, traversable stem, obstacle leaf (leaves, petioles), other (pot, stake, wall).
"""

from __future__ import annotations

import numpy as np

from common.labels import LABEL_NAMES, LABEL_NONE, LABEL_OBSTACLE, LABEL_OTHER, LABEL_TRAVERSABLE
from common.messages import NO_LABEL, SEGMENTER_CLASSES

VOCABULARY: tuple[str, ...] = tuple(SEGMENTER_CLASSES)  # ("leaves", "trunk", "sky", "light", "wall", "curtain", "grate")
LEAVES = VOCABULARY.index("leaves")
TRUNK = VOCABULARY.index("trunk")
BACKGROUND_CLASSES: tuple[str, ...] = tuple(c for c in VOCABULARY if c not in ("leaves", "trunk"))

GT_NONE, GT_TRAVERSABLE, GT_OBSTACLE, GT_OTHER = LABEL_NONE, LABEL_TRAVERSABLE, LABEL_OBSTACLE, LABEL_OTHER
#: the scored ids and their names (no surface is not scored)
GT_NAMES: dict[int, str] = {k: v for k, v in LABEL_NAMES.items() if k != LABEL_NONE}

#: class name -> ground-truth id, for scoring: trunk is traversable, leaves is obstacle,
#: every background class is "other".
CLASS_TO_GT: dict[str, int] = {"trunk": GT_TRAVERSABLE, "leaves": GT_OBSTACLE,
                               **{c: GT_OTHER for c in BACKGROUND_CLASSES}}

__all__ = ["VOCABULARY", "LEAVES", "TRUNK", "NO_LABEL", "BACKGROUND_CLASSES", "CLASS_TO_GT",
           "GT_NONE", "GT_TRAVERSABLE", "GT_OBSTACLE", "GT_OTHER", "GT_NAMES", "to_gt_ids"]


def to_gt_ids(classes: tuple[str, ...] | list[str], index: np.ndarray) -> np.ndarray:
    """Map a class-index image onto ground-truth ids (unknown names and 255 become 0)."""
    lut = np.zeros(256, np.uint8)
    for i, name in enumerate(classes):
        lut[i] = CLASS_TO_GT.get(name, GT_NONE)
    lut[NO_LABEL] = GT_NONE
    return lut[index]
