import numpy as np
import pytest

from sim.errors import PlantError
from sim.plants import list_plants, make_plant
from sim.skeleton import Protrusion

PRESETS = ["dracaena", "olea", "monstera", "ficus"]
BENCH = ["bench_7mm", "bench_16mm", "bench_20mm", "bench_33mm", "bench_junction90", "bench_curve50"]


def test_list_has_presets_and_bench():
    assert set(PRESETS + BENCH) <= set(list_plants())


def test_unknown_plant_and_bad_option_raise_plant_error():
    with pytest.raises(PlantError, match="unknown plant"):
        make_plant("cactus")
    with pytest.raises(PlantError, match="bad options"):
        make_plant("olea", colour="blue")


@pytest.mark.parametrize("name,mm", [("bench_7mm", 7), ("bench_16mm", 16), ("bench_20mm", 20), ("bench_33mm", 33)])
def test_bench_straight_diameter_in_skeleton_and_mesh(name, mm):
    p = make_plant(name)
    seg = p.skeleton[0]
    assert np.allclose(2 * seg.radii, mm / 1000)
    pts, lab = p.sample_surface(3000, seed=1, labels=(1,))
    body = pts[(pts[:, 2] > 0.001) & (pts[:, 2] < seg.length - 0.02)]  # leave out the tip cap
    r = np.linalg.norm(body[:, :2], axis=1)
    # Faceting of the tube is below 0.2 mm at these ring counts.
    assert np.all(np.abs(2 * r - mm / 1000) < 0.0004)
    assert np.allclose(seg.T[:, 2], 1.0)


def test_bench_junction_is_90_degrees_on_16mm(junction90):
    js = junction90.skeleton.junctions()
    assert len(js) == 1
    assert abs(np.degrees(js[0].angle) - 90.0) < 0.1
    assert np.allclose(junction90.skeleton.diameters(), 0.016)
    assert not js[0].parent_ends


def test_bench_curve_radius_is_50mm_on_20mm():
    p = make_plant("bench_curve50")
    seg = p.skeleton[0]
    rc = seg.curvature_radius()
    curved = rc[rc < 0.06]  # the arc, without the two points where it meets the straights
    assert len(curved) > 50
    assert np.all(np.abs(curved - 0.05) < 0.001)
    assert rc.min() > 0.049
    assert np.allclose(2 * seg.radii, 0.020)
    # The arc is a half circle: the stem comes back down 10 cm to the side.
    assert abs(seg.points[-1, 0] - 0.10) < 1e-6


@pytest.mark.parametrize("name", PRESETS)
def test_presets_match_the_paper_specimens(name):
    p = make_plant(name)
    assert abs(p.height_m - p.meta["paper_height_m"]) / p.meta["paper_height_m"] < 0.1
    d = p.skeleton.diameters()
    assert d.min() >= 0.007 - 1e-9 and d.max() <= 0.033 + 1e-9
    assert p.leaf_count > 0
    labels = {part.label for part in p.parts}
    assert labels == {1, 2, 3}
    for j in p.skeleton.junctions():
        assert 0 <= j.angle <= np.pi / 2 + 1e-6


def test_olea_is_forked_with_many_small_leaves(olea):
    roots = olea.skeleton.roots()
    assert roots == [0]
    kids = [j for j in olea.skeleton.junctions() if j.parent == 0]
    assert len(kids) == 2 and all(j.parent_ends for j in kids)
    assert olea.leaf_count > 200
    assert make_plant("ficus").leaf_count < 40


def test_same_seed_same_plant_other_seed_differs():
    a, b, c = make_plant("olea", 3), make_plant("olea", 3), make_plant("olea", 4)
    assert len(a.parts) == len(b.parts)
    for pa, pb in zip(a.parts, b.parts):
        assert np.array_equal(pa.vertices, pb.vertices) and np.array_equal(pa.triangles, pb.triangles)
    assert a.n_triangles() != c.n_triangles() or not np.array_equal(a.parts[0].vertices, c.parts[0].vertices)
    pa, la = a.sample_surface(500, 9)
    pb, lb = b.sample_surface(500, 9)
    assert np.array_equal(pa, pb) and np.array_equal(la, lb)


def test_protrusion_raises_the_stem_surface():
    bump = Protrusion(0, 0.2, 0.0, 0.004, 0.004)
    p = make_plant("bench_16mm", protrusions=[bump])
    pts, _ = p.sample_surface(20000, 2, labels=(1,))
    near = pts[(np.abs(pts[:, 2] - 0.2) < 0.002) & (pts[:, 0] > 0) & (np.abs(pts[:, 1]) < 0.002)]
    assert len(near) > 0
    assert np.max(np.linalg.norm(near[:, :2], axis=1)) > 0.008 + 0.003
    assert p.protrusions == [bump]


def test_sample_surface_labels_follow_area(olea):
    pts, lab = olea.sample_surface(20000, 0)
    assert pts.shape == (20000, 3) and lab.dtype == np.uint8
    area = {k: sum(p.area() for p in olea.parts if p.label == k) for k in (1, 2, 3)}
    frac = np.mean(lab == 2)
    assert abs(frac - area[2] / sum(area.values())) < 0.02


def test_stats_report_what_info_prints(olea):
    st = olea.stats()
    for key in ("height_m", "stem_diameter_mm_min", "stem_diameter_mm_max", "junction_angles_deg", "leaf_count"):
        assert key in st
    assert len(st["junction_angles_deg"]) == len(olea.skeleton.junctions())
