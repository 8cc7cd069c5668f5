"""Backgrounds and lighting (issue 20.1): backdrops where they are said to be, seeded lighting."""

import numpy as np
import pytest

from sim.camera import D405Camera
from sim.errors import SimError
from sim.plant import LABEL_OTHER
from sim.plants import make_plant
from sim.scene import BACKGROUNDS, Background, background, kelvin_rgb, make_scene
from sim.shading import HAVE_NUMBA


@pytest.fixture(scope="module")
def plant():
    return make_plant("bench_7mm")


def test_lab_is_the_old_default_and_names_are_known():
    assert BACKGROUNDS["lab"] == Background()
    assert {"lab", "none", "wall40", "wall25", "curtain_striped"} <= set(BACKGROUNDS)
    with pytest.raises(SimError, match="unknown background"):
        background("garden")


@pytest.mark.parametrize("name,dist", [("wall40", 0.40), ("wall30", 0.30), ("wall25", 0.25)])
def test_wall_stands_at_its_distance_behind_the_plant(plant, name, dist):
    scene = make_scene(plant, BACKGROUNDS[name])
    for z in (0.1, 0.4, 0.8):
        for y in (-0.2, 0.0, 0.2):
            t, label = scene.first_hit([-0.01, y, z], [-1.0, 0.0, 0.0])  # from just past the stem
            assert label == LABEL_OTHER and t == pytest.approx(dist - 0.01, abs=1e-4)


def test_curtain_folds_between_30_and_45_cm(plant):
    scene = make_scene(plant, BACKGROUNDS["curtain_striped"])
    ts = [scene.first_hit([-0.01, y, 0.5], [-1.0, 0.0, 0.0])[0] + 0.01 for y in np.linspace(-0.5, 0.5, 101)]
    assert min(ts) >= 0.30 - 1e-3 and max(ts) <= 0.45 + 1e-3
    assert max(ts) - min(ts) > 0.12  # folded, not flat


def test_curtain_is_striped_in_both_render_paths(plant):
    scene = make_scene(plant, BACKGROUNDS["curtain_striped"])
    T = np.eye(4)  # looking at the curtain from the plant axis: camera z = world -x
    T[:3, :3] = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], float)
    T[:3, 3] = [0.1, 0.15, 0.5]  # beside the stem: it is out of view
    cams = [D405Camera(noise=False)]
    if HAVE_NUMBA:
        slow = D405Camera(noise=False)
        slow.use_numba = False
        cams.append(slow)
    rows = []
    for cam in cams:
        r = cam.render(scene, T)
        row = r.rgb[120, :, :].astype(float).mean(axis=1)
        assert np.all(r.labels[120] == LABEL_OTHER)
        # stripes: the brightness along a row swings between light and dark bands
        assert np.percentile(row, 90) > 1.6 * np.percentile(row, 10)
        rows.append(row)
    if len(rows) == 2:
        assert np.mean(np.abs(rows[0] - rows[1]) <= 2) > 0.99


def test_lighting_varies_by_seed_only_when_asked(plant):
    a = make_scene(plant, None, seed=1)
    b = make_scene(plant, None, seed=1, vary_lighting=True)
    c = make_scene(plant, None, seed=2, vary_lighting=True)
    assert a.lighting.color == (1.0, 0.97, 0.92)
    assert b.lighting.color != c.lighting.color
    assert not np.allclose(b.lighting.key_dir, c.lighting.key_dir)
    assert b.lighting.key != c.lighting.key
    for L in (b.lighting, c.lighting):
        assert L.key_dir[2] > 0 and np.isclose(np.linalg.norm(L.key_dir), 1.0)


def test_colour_temperature_is_warm_to_cool():
    warm, cool = kelvin_rgb(2700), kelvin_rgb(6500)
    assert warm[0] == 1.0 and warm[2] < 0.4  # candle-like: red, little blue
    assert cool[2] == 1.0 and cool[0] > 0.7  # daylight: slightly blue
