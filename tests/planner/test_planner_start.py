"""Where the robot starts: a centroid whose axis points elsewhere than the body is not its state."""

from __future__ import annotations

import numpy as np

from planner_fixtures import gt_map
from services.planner.config import PlannerConfig
from services.planner.planner import Planner

RES = 0.003


def _tilted_edge(max_heading_deg: float):
    """The 16 mm bench at 3 mm with the centroid under the robot given a ragged edge's axis, 50
    degrees off the stem's (the live junction map's lower edge had one 48 degrees off)."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    cfg.search.max_start_heading_deg = max_heading_deg
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    m = planner.manifold
    p, n, b = np.array([0.008, 0.0, 0.15]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    i = planner.locate(p, n, b) >> 2
    a = np.radians(50.0)
    headings = m.headings.copy()
    headings[i] = np.cos(a) * m.headings[i] + np.sin(a) * np.cross(m.normals[i], m.headings[i])
    m.headings = headings
    return planner, i, p, n, b


def test_the_start_skips_a_centroid_whose_axis_is_off_the_bodys():
    planner, tilted, p, n, b = _tilted_edge(45.0)
    node = planner.locate(p, n, b)
    assert node >> 2 != tilted
    assert abs(float(planner.manifold.headings[node >> 2] @ b)) > np.cos(np.radians(45.0))
    assert np.linalg.norm(planner.manifold.points[node >> 2] - p) < 0.005  # a neighbour, still on the map
    assert planner.start_offset(p, n, b) >= planner.start_offset(p, n)


def test_without_the_heading_check_the_tilted_centroid_is_the_start():
    planner, tilted, p, n, b = _tilted_edge(180.0)
    assert planner.locate(p, n, b) >> 2 == tilted


def test_with_no_centroid_along_the_body_near_the_start_falls_back_to_the_normal_alone():
    """On a tight bend the body's chord lies as far off the axis as a ragged edge's does: with no
    centroid along the body within the start offset, the nearest that faces the robot is the start."""
    planner, tilted, p, n, b = _tilted_edge(45.0)
    m = planner.manifold
    near = np.linalg.norm(m.points - p, axis=1) < 0.03
    a = np.radians(50.0)
    headings = m.headings.copy()
    headings[near] = np.cos(a) * m.headings[near] + np.sin(a) * np.cross(m.normals[near], m.headings[near])
    m.headings = headings
    assert planner.locate(p, n, b) >> 2 == tilted
