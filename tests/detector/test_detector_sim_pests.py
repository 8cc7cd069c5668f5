"""Pests in the simulator (issue 25 point 1): kinds, placement by seed and density, ground truth,
rendering in RGB and depth where the truth says, and ``stembot sim info`` listing them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.camera import D405Camera
from sim.errors import PlantError
from sim.materials import MATERIAL_ID
from sim.pests import KINDS, PEST_KINDS, PEST_MATERIALS, PestConfig, pest_views, place_pests, views_of_pests, with_pests
from sim.plants import make_plant

# the issue's figures: body length [mm] and colours per kind
ISSUE_SIZE_MM = {"aphid": (1.0, 3.0), "whitefly": (1.0, 2.0), "beetle": (5.0, 7.0), "caterpillar": (10.0, 60.0)}
ISSUE_COLOURS = {"aphid": {"green", "black"}, "whitefly": {"white"}, "beetle": {"striped"}, "caterpillar": {"green"}}


def test_every_kind_has_the_issues_size_and_colour(pest_plant):
    assert set(PEST_KINDS) == set(KINDS) == set(ISSUE_SIZE_MM)
    pests = pest_plant.pests.pests
    assert {p.kind for p in pests} == set(PEST_KINDS), "density 2 on a dracaena should draw every kind"
    for p in pests:
        lo, hi = ISSUE_SIZE_MM[p.kind]
        assert lo - 1e-6 <= p.size_m * 1000 <= hi + 1e-6, (p.kind, p.size_m)
        assert p.colour in ISSUE_COLOURS[p.kind]
        assert p.organ in ("leaf", "stem", "petiole") and p.side in ("under", "upper", "stem")
        assert (p.side == "stem") == (p.organ == "stem")
        assert np.isfinite(p.position).all() and abs(np.linalg.norm(p.normal) - 1) < 1e-6
    colonies = [p for p in pests if p.kind in ("aphid", "whitefly")]
    assert colonies and all(p.bodies >= 2 for p in colonies), "aphids and whiteflies come in clusters"
    assert all(p.bodies == 1 for p in pests if p.kind in ("beetle", "caterpillar"))


def test_caterpillars_lie_on_stems_or_leaf_midribs(pest_plant):
    cats = [p for p in pest_plant.pests.pests if p.kind == "caterpillar"]
    assert cats
    for p in cats:
        assert p.organ in ("stem", "leaf")


def test_most_leaf_pests_are_on_the_undersides(pest_plant):
    leaf = [p for p in pest_plant.pests.pests if p.organ != "stem"]
    under = [p for p in leaf if p.side == "under"]
    assert len(under) >= 0.6 * len(leaf)
    # an underside is the side whose normal points below the horizon (gravity, not mesh winding)
    assert all(p.normal[2] < 0 for p in under) and all(p.normal[2] >= 0 for p in leaf if p.side == "upper")


def test_pest_bodies_sit_on_the_plant_surface(pest_plant, bare_plant):
    """Each pest's centroid is within its extent of the bare plant's surface (none float)."""
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    for part in bare_plant.parts:
        if part.n_triangles:
            rc.add_triangles(o3d.core.Tensor(part.vertices.astype(np.float32)),
                             o3d.core.Tensor(part.triangles.astype(np.uint32)))
    pos = np.array([p.position for p in pest_plant.pests.pests], np.float32)
    dist = rc.compute_distance(o3d.core.Tensor(pos)).numpy()
    ext = np.array([p.extent_m for p in pest_plant.pests.pests])
    assert np.all(dist <= ext + 0.002), dist - ext


def test_placement_is_seeded_and_scales_with_density(bare_plant):
    a = place_pests(bare_plant, PestConfig(density=1.0, seed=5))
    b = place_pests(bare_plant, PestConfig(density=1.0, seed=5))
    c = place_pests(bare_plant, PestConfig(density=1.0, seed=6))
    assert [p.as_dict() for p in a.pests] == [p.as_dict() for p in b.pests]
    assert [p.as_dict() for p in a.pests] != [p.as_dict() for p in c.pests]
    dense = place_pests(bare_plant, PestConfig(density=3.0, seed=5))
    assert len(dense) > 2 * len(a) > 0
    assert len(place_pests(bare_plant, PestConfig(density=0.0))) == 0
    only = place_pests(bare_plant, PestConfig(density=1.0, seed=5, mix={"beetle": 1.0}))
    assert {p.kind for p in only.pests} == {"beetle"}


@pytest.mark.parametrize("bad", [PestConfig(density=-1.0), PestConfig(density=float("nan")),
                                 PestConfig(mix={"mite": 1.0}), PestConfig(mix={"aphid": 0.0})])
def test_a_bad_pest_config_is_refused(bare_plant, bad):
    with pytest.raises(PlantError):
        place_pests(bare_plant, bad)


@pytest.mark.parametrize("name", ["tomato", "bench_16mm"])
def test_pests_sit_on_crops_and_on_leafless_bench_stems(name):
    plant = with_pests(make_plant(name, 1), PestConfig(density=3.0, seed=1))
    assert len(plant.pests) >= 1
    if name.startswith("bench"):
        assert all(p.organ == "stem" for p in plant.pests.pests)
    assert plant.stats()["pests"]["groups"] == len(plant.pests)


def test_pests_on_an_imported_plant(tmp_path, bare_plant):
    """Placement reads only labelled meshes: a plant loaded from files carries pests too."""
    trimesh = pytest.importorskip("trimesh")
    from sim.importer import load_plant
    from sim.plant import LABEL_LEAF, LABEL_STEM

    for label, fname in ((LABEL_STEM, "stem.ply"), (LABEL_LEAF, "leaf.ply")):
        parts = [p for p in bare_plant.parts if p.label == label]
        mesh = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.triangles, process=False) for p in parts])
        mesh.export(tmp_path / fname)
    plant = load_plant(stem_mesh=tmp_path / "stem.ply", leaf_mesh=tmp_path / "leaf.ply", recenter=False)
    got = with_pests(plant, PestConfig(density=2.0, seed=2))
    assert len(got.pests) >= 3
    assert any(p.side == "under" for p in got.pests.pests)


def _render_pair(pest_scene, bare_scene, T):
    cam = D405Camera(424, 240, noise=False, seed=0)
    return cam, cam.render(pest_scene, T), cam.render(bare_scene, T)


def test_pests_render_in_rgb_and_depth_where_the_truth_says(pest_plant, pest_scene, bare_scene):
    pest_ids = [MATERIAL_ID[m] for m in PEST_MATERIALS]
    checked = 0
    for T in views_of_pests(pest_plant.pests, 6, seed=1):
        cam, with_p, without = _render_pair(pest_scene, bare_scene, T)
        views = pest_views(pest_scene, pest_plant.pests, cam.intrinsics, T)
        on_pest = np.isin(with_p.material, pest_ids)
        # every pest pixel lies in the box of a pest the truth says is visible, and the boxes'
        # pixel counts add up to the pest pixels
        in_box = np.zeros_like(on_pest)
        for v in views:
            in_box[v.box[1]:v.box[3], v.box[0]:v.box[2]] = True
        assert not (on_pest & ~in_box).any()
        assert abs(sum(v.pixels for v in views) - int(on_pest.sum())) <= max(2, 0.02 * on_pest.sum())
        if not on_pest.any():
            continue
        # depth: the pest is in front of the surface it sits on, by at most its own size
        z_p, z_0 = with_p.depth_gt_m[on_pest], without.depth_gt_m[on_pest]
        behind = z_0 > 0
        assert np.all(z_p[behind] < z_0[behind] + 1e-4)
        assert np.median(z_0[behind] - z_p[behind]) < 0.01
        # RGB: pest pixels change colour; pixels off the pests and their shading do not move much
        diff = np.abs(with_p.rgb.astype(int) - without.rgb.astype(int)).sum(2)
        assert diff[on_pest].mean() > 20
        far = ~in_box
        assert np.median(diff[far]) <= 3
        for v in views:  # each box's mean depth is the truth's
            sel = on_pest[v.box[1]:v.box[3], v.box[0]:v.box[2]]
            if sel.sum() >= 4:
                zz = with_p.depth_gt_m[v.box[1]:v.box[3], v.box[0]:v.box[2]][sel]
                assert abs(float(np.median(zz)) - v.depth_m) < 0.02
        checked += 1
    assert checked >= 4, "views aimed at pests should see them"


def test_sim_info_lists_the_pests(procs):
    out = procs.run("sim", "info", "--plant", "dracaena", "--seed", "3", "--pests", "2", "--pest-seed", "3", "--json",
                    timeout=240)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)["pests"]
    assert info["groups"] == len(info["pests"]) > 0 and info["density_per_dm2"] == 2.0
    assert sum(info["by_kind"].values()) == info["groups"]
    first = info["pests"][0]
    assert {"kind", "position", "organ", "side", "size_mm"} <= set(first)
    text = procs.run("sim", "info", "--plant", "dracaena", "--seed", "3", "--pests", "2", "--pest-seed", "3",
                     timeout=240)
    assert text.returncode == 0 and f"pest {info['groups'] - 1}" in text.stdout
    none = procs.run("sim", "info", "--plant", "dracaena", "--json", timeout=240)
    assert "pests" not in json.loads(none.stdout)


def test_sim_export_writes_the_pests_truth_beside_the_frames(tmp_path, procs):
    out = tmp_path / "tum"
    run = procs.run("sim", "export", "--plant", "dracaena", "--seed", "3", "--pests", "2", "--frames", "2",
                    "--out", str(out), timeout=300)
    assert run.returncode == 0, run.stderr
    truth = json.loads((out / "pests.json").read_text())
    plant = with_pests(make_plant("dracaena", 3), PestConfig(density=2.0, seed=3))
    assert truth == [p.as_dict() for p in plant.pests.pests]
    plain = tmp_path / "plain"
    run = procs.run("sim", "export", "--plant", "dracaena", "--frames", "1", "--out", str(plain), timeout=300)
    assert run.returncode == 0 and not (plain / "pests.json").exists()
