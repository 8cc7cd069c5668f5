"""Loop closure (verification, pose graph, neural points moved with anchors) and the mesh."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("skimage")

from services.slam.config import LoopConfig, PreprocessConfig  # noqa: E402
from common.se3 import pose_distance, se3_exp  # noqa: E402
from services.slam.pin.config import PinConfig  # noqa: E402
from services.slam.pin.downsample import voxel_pick  # noqa: E402
from services.slam.pin.loop import LoopCloser, PinKeyframe  # noqa: E402
from services.slam.pin.mapper import Mapper  # noqa: E402
from services.slam.pin.neural_points import NeuralPointMap  # noqa: E402
from services.slam.pin.surface import SurfaceError, extract_mesh, mesh_to_points_chamfer  # noqa: E402
from services.slam.preprocess import DepthProjector  # noqa: E402

PROJECTOR = DepthProjector(PreprocessConfig(pixel_stride=2))


QUICK = PinConfig(first_iterations=40)  # CI budget: a shorter first fit than the default 200


def build(seq, frames_and_anchors, config=None):
    cfg = config or QUICK
    m = NeuralPointMap(cfg, torch.device("cpu"))
    mapper = Mapper(cfg, m)
    local = None
    for i, anchor in frames_and_anchors:
        T = seq.truth[i][1]
        pts = voxel_pick(PROJECTOR.points(seq.frames[i]), cfg.input_voxel_m)
        local = mapper.integrate(pts @ T[:3, :3].T + T[:3, 3], T[:3, 3], i, anchor, 0.0)
    return cfg, m, mapper, local


def test_moving_points_with_their_anchor_moves_the_sdf_rigidly(climb):
    cfg, m, _, local = build(climb, [(0, 0)], dataclasses.replace(PinConfig(), first_iterations=10))
    x = torch.tensor(local.index.points[::7].numpy() + 0.001, dtype=torch.float32)
    with torch.no_grad():
        before = m.query(local, x)
    # A motion that maps the voxel grid onto itself (90 degrees about z, whole-voxel shift), so
    # every query keeps the same neighbours and only the orientation handling is tested.
    v = cfg.voxel_m
    D = np.eye(4)
    D[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    D[:3, 3] = [7 * v, -3 * v, 5 * v]
    m.move_with_anchors({0: D})
    moved = m.local_map(torch.arange(len(m)))
    xd = x @ torch.tensor(D[:3, :3], dtype=torch.float32).T + torch.tensor(D[:3, 3], dtype=torch.float32)
    with torch.no_grad():
        after = m.query(moved, xd)
    both = (before.count >= 2) & (after.count >= 2)
    assert both.float().mean() > 0.9
    err = (before.sdf[both] - after.sdf[both]).abs()
    assert float(err.quantile(0.95)) < 1e-6
    # Without the orientation update the field would not follow: check that it matters.
    m.quaternions[:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    with torch.no_grad():
        unrotated = m.query(m.local_map(torch.arange(len(m))), xd)
    assert float((before.sdf[both] - unrotated.sdf[both]).abs().median()) > 1e-4


def test_loop_closure_corrects_a_drifted_keyframe_and_moves_its_points(climb):
    cfg, m, mapper, _ = build(climb, [(0, 0), (12, 1)])
    truth = [T for _, T in climb.truth]
    # 6.8 mm / 0.86 deg at the keyframe's camera: the rotation is several times the verification
    # registration's own rotation error against this one-frame map (0.05-0.4 deg over simulator
    # seeds), so whether the loop corrects it can be told from that error.
    drift = se3_exp(np.array([0.003, -0.002, 0.0015, 0.0, 0.012, -0.009]))
    kfs = [PinKeyframe(0, 0, 0, truth[0].copy(), np.zeros((0, 3))),
           PinKeyframe(1, 12, 1, truth[12].copy(), np.zeros((0, 3))),
           PinKeyframe(2, 23, 2, drift @ truth[23], np.zeros((0, 3))),
           PinKeyframe(3, 1, 3, drift @ truth[1],
                       voxel_pick(PROJECTOR.points(climb.frames[1]), cfg.source_voxel_m))]
    # The drifted keyframe has points of its own (mapped at the drifted pose).
    pts = voxel_pick(PROJECTOR.points(climb.frames[23]), cfg.input_voxel_m)
    T2 = kfs[2].T_world
    mapper.integrate(pts @ T2[:3, :3].T + T2[:3, 3], T2[:3, 3], 23, 2, 0.0, iterations=3)
    anchored = torch.nonzero(m.anchor == 2).squeeze(1)
    p_before = m.positions[anchored].clone()

    closer = LoopCloser(dataclasses.replace(LoopConfig(), min_keyframe_gap=2, radius_m=0.05,
                                            submap_keyframes=0), cfg)
    for i in range(1, 4):
        closer.add_odometry(kfs, i - 1, i)
    assert closer.candidates(kfs, 3) == [0, 1] or closer.candidates(kfs, 3)[0] == 0
    corrections = closer.try_close(kfs, 3, m)
    assert corrections is not None and (0, 3) in closer.loops
    dt, dr = pose_distance(kfs[3].T_world, truth[1])
    before_t, before_r = pose_distance(drift @ truth[1], truth[1])
    # The graph splits the inconsistency between the loop edges and the odometry edge that
    # carries the drift, and the verification registration has its own error (0.6-1.9 mm,
    # 0.05-0.4 deg), so the keyframe ends within 60 % of its translation drift and half of its
    # rotation drift (measured over simulator seeds 0-3: at most 44 % and 34 %).
    assert dt < 0.6 * before_t, (dt, before_t)
    assert dr < 0.5 * before_r, (np.degrees(dr), np.degrees(before_r))
    np.testing.assert_allclose(kfs[0].T_world, truth[0], atol=1e-9)  # the gauge stays
    # Applied as the backend does: points anchored to keyframe 2 move by exactly its correction.
    m.move_with_anchors(corrections)
    D = torch.tensor(corrections[2], dtype=torch.float32)
    expected = p_before @ D[:3, :3].T + D[:3, 3]
    assert torch.allclose(m.positions[anchored], expected, atol=1e-6)
    assert float((m.positions[anchored] - p_before).norm(dim=1).mean()) > 0.001


def test_no_loop_without_an_old_enough_candidate(climb):
    cfg, m, _, _ = build(climb, [(0, 0)], dataclasses.replace(PinConfig(), first_iterations=2))
    truth = [T for _, T in climb.truth]
    kfs = [PinKeyframe(0, 0, 0, truth[0], np.zeros((0, 3))), PinKeyframe(1, 1, 1, truth[1], np.zeros((0, 3)))]
    closer = LoopCloser(LoopConfig(), cfg)  # min_keyframe_gap 10
    closer.add_odometry(kfs, 0, 1)
    assert closer.candidates(kfs, 1) == []
    assert closer.try_close(kfs, 1, m) is None


def test_mesh_of_the_learnt_stem_is_close_to_the_ground_truth(climb):
    # 100 first steps (half the default): 40 leave the 6 mm voxels' field unfinished (median
    # 2.4 mm; 100 steps: 0.85 mm).
    cfg, m, _, local = build(climb, [(0, 0)], dataclasses.replace(QUICK, first_iterations=100))
    # Mesh the part of the map near the stem and nearest leaves: a box around the stem.
    lo, hi = np.array([-0.04, -0.04, 0.22]), np.array([0.04, 0.04, 0.34])
    mesh = extract_mesh(m, bounds=(lo, hi))
    assert len(mesh.triangles) > 500
    gt, _ = climb.plant.sample_surface(2_000_000, seed=1)
    inside = np.all((gt >= lo - 0.01) & (gt <= hi + 0.01), axis=1)
    stats = mesh_to_points_chamfer(mesh, gt[inside], samples=5000)
    # The paper reports 3.85 mm mean on artificial plants (design target < 2 mm, with a whole
    # climb fused). From one noisy frame: the median within 2 mm, the mean within the paper's.
    assert stats.median_m < 0.002 and stats.mean_m < 0.00385, stats
    with pytest.raises(SurfaceError):
        extract_mesh(NeuralPointMap(cfg, torch.device("cpu")))
