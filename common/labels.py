"""The per-pixel label ids, the one definition: the segmenter's ``Labels``, the data-set folders'
``labels/`` PNGs, the simulator's ground truth and the planner's fixtures all use these numbers."""

from __future__ import annotations

LABEL_NONE = 0
LABEL_TRAVERSABLE = 1  # stem: the robot may climb it
LABEL_OBSTACLE = 2     # leaf: in the way
LABEL_OTHER = 3        # pot, stake, background

LABEL_NAMES: dict[int, str] = {LABEL_NONE: "none", LABEL_TRAVERSABLE: "traversable", LABEL_OBSTACLE: "obstacle",
                               LABEL_OTHER: "other"}
