"""The tuning / held-out split (issue 20.2): disjoint, complete, and each spec renders."""

import numpy as np
import pytest

from sim.depth_model import NOISE_PROFILES
from sim.errors import SimError
from sim.plant import LABEL_OTHER
from sim.plants import PRESETS
from sim.scene import BACKGROUNDS
from sim.splits import CROPS, SceneSpec, gt_points, scenes, sequence


def _key(s: SceneSpec):
    return (s.plant, s.seed, s.background, s.noise)


def test_splits_are_disjoint_and_names_unique():
    tun, held, paper = scenes("tuning"), scenes("held_out"), scenes("paper")
    assert not {_key(s) for s in tun} & {_key(s) for s in held}
    assert not {_key(s) for s in paper} & {_key(s) for s in held}
    # stricter than keys: held-out seeds, backgrounds and noise profiles appear in no tuning scene
    assert not {s.seed for s in tun} & {s.seed for s in held}
    assert not {s.background for s in tun} & {s.background for s in held}
    assert not {s.noise for s in tun} & {s.noise for s in held}
    names = [s.name for s in tun + held + paper]
    assert len(names) == len(set(names))


def test_every_crop_in_both_splits_and_specs_point_at_known_parts():
    for split in ("tuning", "held_out"):
        got = scenes(split)
        assert {s.plant for s in got} == set(CROPS)
        assert all(s.split == split for s in got)
    for s in scenes("tuning") + scenes("held_out") + scenes("paper"):
        assert s.plant in PRESETS and s.background in BACKGROUNDS and s.noise in NOISE_PROFILES
    assert [s.plant for s in scenes("paper")] == ["dracaena", "olea", "monstera", "ficus"]
    assert {(s.background, s.noise) for s in scenes("paper")} == {("lab", "d405")}


def test_held_out_has_the_variants():
    ov = {k: v for s in scenes("held_out") for k, v in s.overrides}
    assert ov.get("support") == "post" and ov.get("stem_colour") == "brown"
    d = sorted(v for s in scenes("held_out") for k, v in s.overrides if k == "stem_diameter_mm")
    assert d[0] <= 6 and d[-1] >= 14


def test_crop_filter_and_bad_input():
    assert {s.plant for s in scenes("held_out", ["pepper"])} == {"pepper"}
    with pytest.raises(SimError, match="unknown split"):
        scenes("test")
    with pytest.raises(SimError, match="no 'cactus'"):
        scenes("tuning", ["cactus"])


def test_sequence_renders_with_the_spec_noise_profile():
    spec = scenes("held_out", ["pepper"])[0]
    frames = list(sequence(spec, 3))
    assert len(frames) == 3
    f = frames[-1]
    assert f.depth.shape == (240, 424) and f.rgb.shape == (240, 424, 3)
    valid = f.depth_m[f.depth_m > 0]
    assert valid.size and valid.min() >= 0.07 and valid.max() <= 0.5  # d405_harsh limits
    assert spec.camera().config.depth == NOISE_PROFILES["d405_harsh"]


def test_gt_points_include_the_in_range_wall_only():
    spec = next(s for s in scenes("held_out") if s.background == "wall25")
    plant = spec.make_plant()
    pts, lab = gt_points(spec, 20000, plant=plant)
    bg = pts[20000:]
    assert len(bg) > 1000 and np.all(lab[20000:] == LABEL_OTHER)
    # the wall plane: 0.25 m behind the plant axis on -x
    on_wall = np.abs(bg[:, 0] + 0.25) < 1e-6
    assert on_wall.mean() > 0.9
    # nothing farther from the stems than the camera can measure
    from scipy.spatial import cKDTree

    axis = np.concatenate([s.points for s in plant.skeleton.segments])
    d, _ = cKDTree(axis).query(bg)
    assert d.max() < 0.56
    # background sampled at the plant's density: a square metre of wall holds ~ n / plant area
    density = 20000 / sum(p.area() for p in plant.parts)
    wall_area = len(bg) / density
    assert 0.2 < wall_area < 3.0


def test_paper_sequence_is_the_old_climb_frame_for_frame():
    from sim.sequence import climb_sequence

    spec = scenes("paper", ["olea"])[0]
    a = list(sequence(spec, 2))
    b = list(climb_sequence("olea", 2, seed=0))
    assert all(np.array_equal(x.depth, y.depth) and np.array_equal(x.rgb, y.rgb) for x, y in zip(a, b))


def test_crop_climb_turns_round_the_stem_and_keeps_clear_of_the_support():
    spec = next(s for s in scenes("tuning") if dict(s.overrides).get("support") == "post")
    plant = spec.make_plant()
    sx, sy = plant.meta["support_xy"]
    r = plant.meta["support_radius"]
    angles, clear = [], []
    for f in sequence(spec, 60, plant=plant):
        st = f.robot_state
        assert not st["stalled"] and st["segment"] == 0
        angles.append(st["angle"])
        c = f.T_world_camera[:3, 3]
        clear.append(np.hypot(c[0] - sx, c[1] - sy) - r)
    assert min(clear) > 0.005  # the camera never enters the post
    assert np.ptp(angles) > 1.0  # it turns round the vine, not only climbs
