"""The facts written once in ``common``: the D405's specifications and the label ids, which the
simulator and the data-set format derive from instead of restating."""

from __future__ import annotations

import pytest

from common import d405
from common.labels import LABEL_NAMES, LABEL_OBSTACLE, LABEL_TRAVERSABLE


def test_the_pinhole_model_matches_the_published_field_of_view():
    h, v = d405.fov_deg(1280, 720)
    assert abs(h - d405.HFOV_DEG) < 3.0 and abs(v - d405.VFOV_DEG) < 1.0
    for (w, hh) in d405.MODES:  # every mode keeps the pixel aspect: fx == fy, centre near the middle
        k = d405.intrinsics(w, hh)
        assert k.fx == k.fy and abs(k.cx - w / 2) < 2 and abs(k.cy - hh / 2) < 2 and (k.width, k.height) == (w, hh)
    assert 0 < d405.NEAR_M < d405.FAR_M


def test_an_unknown_mode_is_refused_by_name():
    with pytest.raises(d405.D405ModeError, match="no 800x600 mode"):
        d405.intrinsics(800, 600)
    from sim.camera import d405_intrinsics
    from sim.errors import CameraError

    with pytest.raises(CameraError, match="no 800x600 mode"):
        d405_intrinsics(800, 600)


def test_the_simulator_and_the_data_sets_use_the_one_definition():
    import common.datasets as datasets
    import sim.camera
    import sim.depth_model
    import sim.plant

    assert sim.camera.D405_MODES is d405.MODES and sim.camera.D405_DEPTH_SCALE == d405.DEPTH_SCALE
    assert sim.depth_model.DepthNoiseConfig().max_range_m == d405.FAR_M
    assert sim.plant.LABEL_STEM == LABEL_TRAVERSABLE and sim.plant.LABEL_LEAF == LABEL_OBSTACLE
    assert datasets.LABEL_NAMES is LABEL_NAMES is sim.plant.LABEL_NAMES
    assert LABEL_NAMES == {0: "none", 1: "traversable", 2: "obstacle", 3: "other"}
