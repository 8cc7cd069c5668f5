"""The pest parts of the report: found pests against the truth by kind, one gallery crop per
found pest from its best view, and a map picture with each pest where it is."""

from __future__ import annotations

import numpy as np

from common.messages import Detection
from services.semantics.detector.fusion import PestFusion
from services.semantics.detector.gallery import KIND_BGR, crops, gallery_image, map_picture, score_lines
from sim.camera import D405Camera
from sim.pests import pest_views, views_of_pests


def _perfect_run(pest_plant, pest_scene, n=10):
    """Truth boxes as detections (a perfect detector) through fusion, keeping each frame's RGB."""
    cam = D405Camera(424, 240, noise=False)
    k = cam.intrinsics
    fusion, frames, seen, shown = PestFusion(), {}, set(), {}
    for seq, T in enumerate(views_of_pests(pest_plant.pests, n, seed=7)):
        views = [v for v in pest_views(pest_scene, pest_plant.pests, k, T) if v.pixels >= 6]
        frames[seq] = cam.render(pest_scene, T).rgb
        seen.update(v.pest_id for v in views)
        for v in views:
            shown.setdefault(v.pest_id, set()).add(seq)
        fusion.add([Detection(v.kind, np.array(v.box, float), 0.9, v.depth_m,
                              2 * pest_plant.pests.pests[v.pest_id].extent_m) for v in views], k, T, seq)
    return fusion, frames, seen, shown


def test_one_crop_per_found_pest_from_a_frame_that_saw_it(pest_plant, pest_scene):
    fusion, frames, seen, shown = _perfect_run(pest_plant, pest_scene)
    est = fusion.estimates()
    items = crops(fusion, frames)
    assert len(items) == len(est) >= 3
    assert len({it.estimate.id for it in items}) == len(items)
    right = 0
    for it in items:
        assert it.crop.shape == (96, 96, 3) and it.crop.std() > 5
        truth = [p for p in pest_plant.pests.pests if p.kind == it.estimate.label
                 and np.linalg.norm(p.position - it.estimate.position) <= p.extent_m + 0.01]
        right += any(it.seq in shown.get(p.id, ()) for p in truth)  # the crop is of a frame that saw it
    assert right >= 0.8 * len(items)
    grid = gallery_image(items, columns=4)
    assert grid.shape[1] == 4 * 96 and grid.shape[0] == ((len(items) + 3) // 4) * (96 + 16)
    assert crops(fusion, {}) == []  # frames not kept: no crops, no error


def test_the_map_picture_marks_each_pest_in_its_kinds_colour(pest_plant, pest_scene):
    fusion, _, _, _ = _perfect_run(pest_plant, pest_scene, n=6)
    est = fusion.estimates()
    pts = np.concatenate([p.vertices for p in pest_plant.parts])[::50]
    img, where = map_picture(est, pts)
    assert set(where) == {e.id for e in est}
    for e in est:
        u, v = where[e.id]
        if all(np.hypot(u - a, v - b) > 14 for i, (a, b) in where.items() if i != e.id):  # not covered
            assert tuple(int(x) for x in img[v, u]) == KIND_BGR[e.label]
    # higher pests are drawn higher up the picture
    lo, hi = min(est, key=lambda e: e.position[2]), max(est, key=lambda e: e.position[2])
    if hi.position[2] - lo.position[2] > 0.01:
        assert where[hi.id][1] < where[lo.id][1]


def test_found_pests_against_the_truth_by_kind(pest_plant, pest_scene):
    fusion, _, seen, _ = _perfect_run(pest_plant, pest_scene)
    sc, lines = score_lines(fusion.estimates(), pest_plant.pests.pests, seen)
    pooled = sc.pooled()
    # a perfect detector: what is missed is fusion's (two colonies of one kind within each
    # other's uncertainty merge) and scoring's
    assert pooled.truth == len(seen) and pooled.recall >= 0.8 and pooled.precision >= 0.8
    assert lines[0].split()[:2] == ["kind", "found"] and lines[-1].startswith("all")
    under, _ = score_lines(fusion.estimates(), pest_plant.pests.pests, seen, only_sides=("under",))
    n_under = sum(pest_plant.pests.pests[i].side == "under" for i in seen)
    assert under.pooled().truth == n_under
    # a report that found nothing has recall 0 and no precision
    none, lines = score_lines([], pest_plant.pests.pests, seen)
    assert none.pooled().recall == 0 and lines[-1].split()[-1] == "-"
