"""Per-class IoU of the weight-free backend against the simulator's ground truth, all four presets.

Frames come from seeds and viewpoints the thresholds were not read from (they were set on seeds
0-1): three plants per preset, four inspection views of each. The bounds are the issue's targets:
traversable IoU >= 0.85 on dracaena and olea, >= 0.7 on monstera (low stem/leaf colour contrast)
and ficus. The colour-only baseline runs on the same frames, to show what the geometry adds
where colour cannot tell stem from leaf.
"""

import pytest

from services.semantics.segmenter.config import SegmenterBackendConfig
from services.semantics.segmenter.evaluate import render_frames, score
from services.semantics.segmenter.registry import make_segmenter

SEEDS = (10, 11, 12)
VIEWS = 4
TARGET = {"dracaena": 0.85, "olea": 0.85, "monstera": 0.70, "ficus": 0.70}


@pytest.fixture(scope="module")
def segmenters():
    return {b: make_segmenter(SegmenterBackendConfig(backend=b)) for b in ("geometric", "colour")}


@pytest.mark.slow
@pytest.mark.parametrize("plant", list(TARGET))
def test_traversable_iou_meets_the_target(plant, segmenters):
    frames = list(render_frames(plant, SEEDS, VIEWS))
    geo = score(segmenters["geometric"], frames)
    col = score(segmenters["colour"], frames)
    print(plant, "geometric", geo.iou, "colour", col.iou)
    assert geo.frames == len(SEEDS) * VIEWS
    assert geo.iou["traversable"] >= TARGET[plant], geo.iou
    assert geo.iou["obstacle"] >= 0.6, geo.iou
    if plant == "monstera":
        # green stems among green leaves: colour alone finds no stem, the geometry does
        assert col.iou["traversable"] < 0.2 and geo.iou["traversable"] > col.iou["traversable"] + 0.5
