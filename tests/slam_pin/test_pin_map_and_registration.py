"""Neural map queries, online training, SDF registration and its failure detection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from common.errors import ConfigError  # noqa: E402
from common.se3 import pose_distance, se3_exp  # noqa: E402
from services.slam.config import resolve_config  # noqa: E402
from services.slam.pin.config import PinConfig, room_pin_config, scaled  # noqa: E402
from services.slam.pin.downsample import voxel_pick  # noqa: E402
from services.slam.pin.mapper import Mapper  # noqa: E402
from services.slam.pin.neural_points import NeuralPointMap  # noqa: E402
from services.slam.pin.registration import range_weights, register  # noqa: E402
from services.slam.pin.replay import ReplayPool  # noqa: E402
from services.slam.pin.sampler import BEHIND, FREE, sample_rays  # noqa: E402
from services.slam.preprocess import DepthProjector  # noqa: E402
from services.slam.config import PreprocessConfig  # noqa: E402

CPU = torch.device("cpu")
PROJECTOR = DepthProjector(PreprocessConfig(pixel_stride=2))


class Learnt:
    def __init__(self, seq, frames=(0,), config: PinConfig | None = None):
        # CI budget: half the default 200 first-frame steps. 40 left the single-frame checks
        # below within their noise (registration 0.8-1.3 mm over configs, seeds and step counts).
        self.config = config or PinConfig(first_iterations=100)
        self.map = NeuralPointMap(self.config, CPU)
        self.mapper = Mapper(self.config, self.map)
        self.seq = seq
        for i in frames:
            T = seq.truth[i][1]
            pts = voxel_pick(PROJECTOR.points(seq.frames[i]), self.config.input_voxel_m)
            self.local = self.mapper.integrate(pts @ T[:3, :3].T + T[:3, 3], T[:3, 3], i, 0, 0.0)

    def source(self, i):
        return voxel_pick(PROJECTOR.points(self.seq.frames[i]), self.config.source_voxel_m)


@pytest.fixture(scope="module")
def learnt(climb):
    return Learnt(climb, frames=(0, 2))


def true_surface_points(seq, i):
    """World points of the exact (noise-free) first surface along the strided pixels."""
    r = seq.renders[i]
    f = dataclasses.replace(seq.frames[i], depth=np.clip(np.rint(r.depth_gt_m * 1e4), 0, 65535).astype(np.uint16))
    T = seq.truth[i][1]
    return PROJECTOR.points(f) @ T[:3, :3].T + T[:3, 3]


def test_weights_are_inverse_distance_and_the_gradient_is_analytic(learnt):
    m, local = learnt.map, learnt.local
    x = torch.tensor(true_surface_points(learnt.seq, 0)[::40], dtype=torch.float32)
    slots, dist = local.index.knn(x, m.config.knn)
    ok = (slots >= 0).sum(1) >= 2
    assert ok.float().mean() > 0.9
    # Gradient: autograd against central differences of the same field.
    sdf, grad, cnt = m.query_with_gradient(local, x[ok][:50].double().float())
    h = 2e-5
    fd = []
    with torch.no_grad():
        for a in range(3):
            e = torch.zeros(3)
            e[a] = h
            fd.append((m.query(local, x[ok][:50] + e).sdf - m.query(local, x[ok][:50] - e).sdf) / (2 * h))
    fd = torch.stack(fd, 1)
    err = (fd - grad).norm(dim=1)
    assert float(err.median()) < 0.05  # float32 differences of a smooth field


def test_learnt_sdf_is_zero_on_the_true_surface_and_signed_off_it(learnt):
    m, local = learnt.map, learnt.local
    x = torch.tensor(true_surface_points(learnt.seq, 0), dtype=torch.float32)
    origin = torch.tensor(learnt.seq.truth[0][1][:3, 3], dtype=torch.float32)
    u = (x - origin) / (x - origin).norm(dim=1, keepdim=True)
    sdf0, g0, c0 = m.query_with_gradient(local, x)
    ok = c0 >= 2
    assert ok.float().mean() > 0.9
    # D405 noise at 12-50 cm is 0.3-2.5 mm; the learnt surface must sit well inside that.
    assert float(sdf0[ok].abs().median()) < 0.0008
    assert 0.8 < float(g0[ok].norm(dim=1).median()) < 1.25  # Eikonal: a distance field
    front = m.query(local, x - 0.002 * u)
    behind = m.query(local, x + 0.002 * u)
    both = ok & (front.count >= 2) & (behind.count >= 2)
    assert float((front.sdf[both] > behind.sdf[both]).float().mean()) > 0.9
    # 2 mm in front of / behind the surface along the ray (projective; the true distance is
    # shorter on oblique surfaces): each side clearly signed, and the field falls by well over a
    # third of the 4 mm between them (measured over simulator seeds 0-2: 0.70-1.2 mm in front,
    # -1.2 to -1.9 mm behind, 2.3-2.7 mm apart).
    assert float(front.sdf[both].median()) > 0.0005 and float(behind.sdf[both].median()) < -0.0005
    assert float((front.sdf[both] - behind.sdf[both]).median()) > 0.0016


def test_decoder_freezes_after_the_configured_number_of_frames(climb):
    cfg = dataclasses.replace(PinConfig(), freeze_decoder_after=1, first_iterations=5, iterations=2)
    run = Learnt(climb, frames=(0,), config=cfg)
    before = [p.detach().clone() for p in run.map.decoder.parameters()]
    feats_before = run.map.features.clone()
    T = climb.truth[1][1]
    pts = voxel_pick(PROJECTOR.points(climb.frames[1]), cfg.input_voxel_m)
    run.mapper.integrate(pts @ T[:3, :3].T + T[:3, 3], T[:3, 3], 1, 0, 0.0)
    assert run.map.decoder.frozen()
    assert all(torch.equal(a, b) for a, b in zip(before, run.map.decoder.parameters()))
    assert not torch.equal(feats_before, run.map.features[: len(feats_before)])  # features still learn
    assert len(run.mapper.pool) > 0


def test_registration_recovers_a_perturbed_pose(learnt):
    T1 = learnt.seq.truth[1][1]
    start = se3_exp(np.array([0.002, -0.0015, 0.001, 0.01, -0.008, 0.006])) @ T1
    trace = []
    res = register(learnt.map, learnt.local, learnt.source(1), start, learnt.config, trace=trace)
    assert res.ok, res.reason
    dt, dr = pose_distance(res.T, T1)
    # Start 2.7 mm / 0.8 deg off. A map of two noisy frames (0.3-2.5 mm depth noise) brings it
    # within 1.5 mm and a quarter degree (the remaining error lies along the stem's weakly
    # constrained sideways-and-yaw direction; measured 1.3 mm with the 6 mm voxel, under 1 mm
    # with 4 mm, whose finer points fit two frames closer but drift over a sequence).
    assert dt < 0.0015 and dr < np.radians(0.25)
    assert res.iterations <= learnt.config.max_iterations
    assert trace[-1][0] < trace[0][0]  # the mean |SDF| went down


def test_registration_fails_on_too_few_valid_points(learnt):
    far = learnt.source(1) + np.array([0.0, 0.0, 3.0])  # nothing of the map out there
    res = register(learnt.map, learnt.local, far, learnt.seq.truth[1][1], learnt.config)
    assert not res.ok and "too few valid points" in res.reason
    empty = register(learnt.map, learnt.local, np.zeros((0, 3)), np.eye(4), learnt.config)
    assert not empty.ok


def test_registration_fails_when_the_residual_grows(learnt):
    # An absurd damping-free step on a badly wrong start: the LM runs away or ends far off.
    cfg = dataclasses.replace(learnt.config, max_residual_growth=0.0, lm_lambda=0.0)
    start = se3_exp(np.array([0.004, 0.004, 0.0, 0.05, 0.05, 0.0])) @ learnt.seq.truth[1][1]
    res = register(learnt.map, learnt.local, learnt.source(1), start, cfg)
    assert not res.ok
    assert "grew" in res.reason or "residual" in res.reason or "valid" in res.reason


def test_config_scales_with_the_voxel_and_rejects_bad_options():
    room = room_pin_config()
    d405 = PinConfig()
    ratio = room.voxel_m / d405.voxel_m
    for name in ("sigma_m", "surface_range_m", "behind_m"):  # PIN-SLAM's ratios in both presets
        assert getattr(room, name) == pytest.approx(getattr(d405, name) * ratio)
    for name in ("source_voxel_m", "kernel_m", "input_voxel_m"):
        assert getattr(room, name) == pytest.approx(getattr(scaled(0.04), name))
    assert scaled(d405.voxel_m).sigma_m == pytest.approx(d405.sigma_m)
    # typed settings: a section of SlamConfig, set and checked like every other one
    assert resolve_config("d405", overrides={"pin.voxel_m": "0.005"}, env={}).pin.voxel_m == 0.005
    assert resolve_config("d405", env={"STEMBOT_SLAM_PIN__KNN": "4"}).pin.knn == 4
    assert resolve_config("room", env={}).pin == room_pin_config()
    with pytest.raises(ConfigError, match="no_such_option"):
        resolve_config("d405", overrides={"pin.no_such_option": "1"}, env={})
    with pytest.raises(ConfigError, match="seed"):
        resolve_config("d405", overrides={"pin.seed": "one"}, env={})
    with pytest.raises(ConfigError):
        resolve_config("d405", overrides={"pin.map_every_frames": "0"}, env={})
    with pytest.raises(ConfigError, match="relocalise_residual_ratio"):
        resolve_config("d405", overrides={"pin.relocalise_residual_ratio": "0.8"}, env={})
    with pytest.raises(ConfigError, match="behind_samples"):
        resolve_config("d405", overrides={"pin.behind_samples": "-1"}, env={})
    with pytest.raises(ConfigError):
        resolve_config("d405", overrides={"pin.knn": "40"}, env={})


def test_range_weights_follow_the_depth_noise():
    z = torch.tensor([0.10, 0.20, 0.25, 0.50], dtype=torch.float64)
    w = range_weights(z, 0.25, 4.0)
    assert float(w.mean()) == pytest.approx(1.0)
    assert float(w[0]) == pytest.approx(float(w[2])) and float(w[1]) == pytest.approx(float(w[2]))
    assert float(w[3] / w[2]) == pytest.approx(0.5**4)  # noise ~ z^2: variance ~ z^4
    assert float((range_weights(z, 0.25, 2.0)[3] / range_weights(z, 0.25, 2.0)[2])) == pytest.approx(0.25)
    assert torch.equal(range_weights(z, 0.0, 4.0), torch.ones_like(z))


def test_samples_carry_their_ray_depth_through_the_replay_pool():
    cfg = PinConfig()
    gen = torch.Generator().manual_seed(3)
    origin = torch.tensor([0.01, -0.02, 0.3])
    pts = origin + torch.tensor([[0.0, 0.0, 0.12], [0.05, 0.0, 0.30], [0.0, -0.1, 0.45]])
    s = sample_rays(pts, origin, cfg, gen)
    per_ray = cfg.surface_samples + cfg.free_samples + cfg.behind_samples
    expected = (pts - origin).norm(dim=1).repeat_interleave(per_ray)
    assert torch.allclose(s.depth, expected)
    pool = ReplayPool(1000, CPU)
    pool.add(s, anchor=0, travel=0.0)
    pool.filter_local(origin.numpy(), 1.0, 0.0, 1.0)
    drawn = pool.draw(200, gen)
    # Each drawn sample still belongs to its own ray: range to it plus its label = the ray's depth.
    assert torch.allclose((drawn.points - origin).norm(dim=1) + drawn.labels, drawn.depth, atol=1e-5)
    assert set(np.round(drawn.depth.numpy(), 5)) <= set(np.round(expected.numpy(), 5))


def test_points_beyond_the_mapping_range_are_not_mapped(climb, pin_config):
    from services.slam.backend import make_backend

    counts = {}
    for limit in (0.0, 0.15):
        backend = make_backend(pin_config(map_max_range_m=limit, first_iterations=2))
        backend.process(climb.frames[0])  # first pose: identity, so world = camera frame
        z = backend.map.positions[:, 2]
        counts[limit] = len(z)
        if limit:
            assert float(z.max()) <= limit + backend.pin.voxel_m
    assert 0 < counts[0.15] < counts[0.0]


def test_free_space_samples_reach_the_loss_as_often_as_those_behind(learnt):
    """Only samples with neural points around them have an SDF and enter the loss, and neural
    points sit on surfaces. Free samples spread from 0.3 of the depth (PIN-SLAM's range) mostly
    fell where nothing answers, so the surface band was pressed from behind only and the learnt
    surface sat in front of the true one (docs/slam-pin.md, round 4). The default keeps them
    within 5 % of the depth in front of the band (measured here: 95 % of the free samples and
    93 % of those behind answered; 13 % of the free ones from 0.3 of the depth)."""
    m, local, c = learnt.map, learnt.local, learnt.config
    T = learnt.seq.truth[3][1]
    pts = voxel_pick(PROJECTOR.points(learnt.seq.frames[3]), c.input_voxel_m) @ T[:3, :3].T + T[:3, 3]
    origin = torch.tensor(T[:3, 3], dtype=torch.float32)

    def answered(config):
        s = sample_rays(torch.tensor(pts, dtype=torch.float32), origin, config, torch.Generator().manual_seed(0))
        ok = m.query(local, s.points).count >= c.min_neighbours
        return [float(ok[s.kind == k].float().mean()) for k in (FREE, BEHIND)]

    free, behind = answered(c)
    assert behind > 0.8 and free > 0.75 * behind, (free, behind)
    free_wide, _ = answered(dataclasses.replace(c, free_begin_ratio=0.3))
    assert free_wide < 0.5 * behind, (free_wide, behind)
