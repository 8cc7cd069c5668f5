"""Crop presets (issue 20.1): they build, have their crop's features and stay climbable."""

import numpy as np
import pytest

from sim.errors import PlantError
from sim.plant import LABEL_LEAF, LABEL_OTHER, LABEL_STEM
from sim.plants import list_plants, make_plant
from sim.robot import RobotState, SimRobot
from sim.sequence import ClimbController
from sim.splits import CROPS

VARIANTS = [("tomato", {}), ("pepper", {}), ("cucumber", {}), ("cucumber", {"support": "post"}),
            ("tomato", {"stem_diameter_mm": 16}), ("pepper", {"stem_diameter_mm": 5, "stem_colour": "brown"})]


def test_crops_are_presets_and_deterministic():
    assert set(CROPS) <= set(list_plants())
    for name in CROPS:
        a, b = make_plant(name, 3), make_plant(name, 3)
        assert all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, b.parts))
        assert not np.array_equal(a.parts[0].vertices, make_plant(name, 4).parts[0].vertices)


@pytest.mark.parametrize("name", CROPS)
@pytest.mark.parametrize("seed", [0, 101])
def test_crop_main_stem_diameter_and_labels(name, seed):
    p = make_plant(name, seed)
    d = p.skeleton.diameters()
    assert d.min() >= 0.005 - 1e-9 and d.max() <= 0.016 + 1e-9
    labels = {q.label for q in p.parts}
    assert {LABEL_STEM, LABEL_LEAF, LABEL_OTHER} <= labels
    assert any(q.material.startswith("pot") for q in p.parts)


def test_overrides_change_only_what_they_name():
    a = make_plant("tomato", 5)
    b = make_plant("tomato", 5, stem_colour="brown")
    assert np.array_equal(a.skeleton[0].points, b.skeleton[0].points)
    assert {q.material for q in b.parts if q.label == LABEL_STEM} == {"stem_crop_4"}
    g = make_plant("tomato", 5, stem_colour="green")
    assert {q.material for q in g.parts if q.label == LABEL_STEM} == {"stem_crop_0"}
    thin = make_plant("cucumber", 5, stem_diameter_mm=5)
    assert thin.skeleton[0].radii[0] == pytest.approx(0.0025)
    with pytest.raises(PlantError, match="stem_diameter_mm"):
        make_plant("pepper", 0, stem_diameter_mm=30)
    with pytest.raises(PlantError, match="stem_colour"):
        make_plant("pepper", 0, stem_colour="purple")
    with pytest.raises(PlantError, match="support"):
        make_plant("cucumber", 0, support="wire")


def test_tomato_has_stake_with_ties_nodes_side_shoots_and_compound_leaves():
    p = make_plant("tomato", 0)
    mats = {q.material: q for q in p.parts}
    stake, twine = mats["bamboo"], mats["twine"]
    assert stake.label == LABEL_OTHER and twine.label == LABEL_OTHER
    sx, sy = p.meta["support_xy"]
    seg = p.skeleton[0]
    # ties: loops at several heights, each enclosing both the stem and the stake
    zs = np.unique(np.round(twine.vertices[:, 2], 2))
    heights = [z for z in zs if np.sum(np.abs(twine.vertices[:, 2] - z) < 0.003) > 50]
    assert len(heights) >= 3
    v = twine.vertices[np.abs(twine.vertices[:, 2] - heights[0]) < 0.003]
    stem_c = seg.points[np.argmin(np.abs(seg.points[:, 2] - heights[0]))]
    for c in (stem_c[:2], np.array([sx, sy])):
        ang = np.unwrap(np.sort(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0])))
        assert ang.max() - ang.min() > 1.9 * np.pi  # the loop goes all round it
    # the stem never runs into the stake
    r_k = p.meta["support_radius"]
    gap = np.linalg.norm(seg.points[:, :2] - [sx, sy], axis=1) - seg.radii - r_k
    assert gap[seg.points[:, 2] < stake.vertices[:, 2].max()].min() > 0.002
    # nodes (small bumps under the torque limit), side shoots above the clear main stem
    assert len(p.protrusions) >= 8 and max(b.height for b in p.protrusions) < 0.003
    kids = p.skeleton.children(0)
    assert kids and min(p.skeleton[k].parent_s for k in kids) >= 0.44
    # compound leaves: many more blades than nodes
    assert p.leaf_count > 4 * len(p.protrusions)


def test_pepper_forks_dichotomously_above_the_clear_stem():
    p = make_plant("pepper", 0)
    forks = [j for j in p.skeleton.junctions() if j.parent == 0]
    assert len(forks) == 2 and all(j.parent_ends for j in forks)
    assert p.skeleton[0].length >= 0.44
    a, b = (j.direction for j in forks)
    assert np.degrees(np.arccos(np.clip(np.dot(a, b), -1, 1))) > 30  # the two arms diverge
    assert any(j.parent_ends for j in p.skeleton.junctions() if j.parent != 0)  # and fork again


@pytest.mark.parametrize("support", ["string", "post"])
def test_cucumber_vine_winds_round_its_support_with_tendrils(support):
    p = make_plant("cucumber", 0, support=support)
    seg = p.skeleton[0]
    sx, sy = p.meta["support_xy"]
    rel = seg.points[:, :2] - [sx, sy]
    turn = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    assert abs(turn[-1] - turn[0]) > 2 * np.pi  # at least one full turn round the support
    dist = np.linalg.norm(rel, axis=1)
    assert (dist - seg.radii).min() >= p.meta["support_radius"] - 1e-6  # never inside it
    mat = {"string": "string", "post": "post_wood"}[support]
    assert any(q.material == mat and q.label == LABEL_OTHER for q in p.parts)
    tendrils = [q for q in p.parts if q.material == "tendril"]
    assert tendrils and tendrils[0].label == LABEL_LEAF
    assert len(tendrils[0].vertices) > 1000


@pytest.mark.parametrize("name,kw", VARIANTS)
def test_main_stem_climbable_for_0_4_m(name, kw):
    """The simulated robot climbs the main stem from s = 0.04 for 0.4 m without a stall."""
    p = make_plant(name, 1, **kw)
    robot = SimRobot(p, start=RobotState(0, 0.04, 0.0, None), seed=1)
    ctl = ClimbController(setpoint_m=0.020, yaw_wave=0.0)
    dt = 1 / 90
    while robot.odometry < 0.40 and robot.time < 40:
        robot.step(dt, *ctl.command(robot, dt))
        assert not robot.stalled, robot.stall_reason
    assert robot.odometry >= 0.40
    assert robot.segment == 0 or p.skeleton.parent_junction(robot.segment) is not None


@pytest.mark.parametrize("name", CROPS)
def test_mission_goal_30cm_up_the_main_stem(name):
    from sim.missions import mission_for

    m = mission_for(make_plant(name, 0))
    assert m.goal_kind == "state" and m.climb_m == pytest.approx(0.30)
