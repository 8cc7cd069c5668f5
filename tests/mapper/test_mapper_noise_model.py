"""The noise-aware inverse sensor model: a hit counts by the chance that its surface lies in the
hit voxel given the depth noise, and a voxel starts from the occupancy prior, so one far noisy
hit cannot occupy a voxel while repeated consistent hits do, and hits scattered by noise along
the ray occupy nothing; the noise model travels with each stored observation."""

import math

import numpy as np
import pytest
from conftest import intrinsics, pose

from common.messages import SEGMENTER_CLASSES, Frame, Intrinsics, Labels, Pose
from services.semantics.mapper.config import MapperConfig, OctreeConfig
from services.semantics.mapper.logodds import decide
from services.semantics.mapper.mapper import Mapper
from services.semantics.mapper.octree import SemanticOctree
from services.semantics.mapper.rays import Scan, ScanError, hit_weight

RES = 0.003
Z = 0.4005  # mid-voxel along the optical axis
SIGMA_2VOX = 2 * RES / Z**2  # sigma_z = 2 voxels at Z (a D405 at 40 cm, 424x240, sigma_d ~ 0.2 px)


def one_ray(z: float, sigma_per_m2: float) -> Scan:
    """A 1x1 depth image: one ray along the optical axis ending at depth ``z``, labelled class 1."""
    return Scan(np.array([[z]], np.float32), 100.0, 100.0, 0.0, 0.0, pose(), np.array([[1]], np.int8),
                sigma_per_m2=sigma_per_m2)


def occupied_along_axis(tree: SemanticOctree) -> list[int]:
    """Depth indices of the occupied voxels (the ray's voxels are at x = y = 0)."""
    index, val = tree.voxels()
    occ = np.asarray(index)[decide(val) > 0]
    return sorted(int(k[2]) for k in occ)


def test_one_far_noisy_hit_does_not_occupy_but_repeated_consistent_hits_do():
    tree = SemanticOctree(OctreeConfig(resolution=RES))
    tree.insert_scan(one_ray(Z, SIGMA_2VOX))
    assert occupied_along_axis(tree) == []  # one hit, 2 voxels of noise: evidence, not a surface
    val, known = tree.lookup(np.array([[0, 0, int(Z / RES)]]))
    assert known[0] and 0 > val[0, 1] > OctreeConfig().prior  # it did count, a little
    for _ in range(15):  # the same surface seen again and again: consistent hits add up
        tree.insert_scan(one_ray(Z, SIGMA_2VOX))
    assert occupied_along_axis(tree) == [int(Z / RES)]


def test_a_certain_hit_counts_fully_and_a_noisy_one_needs_more_scans():
    def scans_to_occupy(sigma: float) -> int:
        tree = SemanticOctree(OctreeConfig(resolution=RES))
        for n in range(1, 60):
            tree.insert_scan(one_ray(Z, sigma))
            if occupied_along_axis(tree):
                return n
        return 0

    certain, noisy = scans_to_occupy(0.0), scans_to_occupy(SIGMA_2VOX)
    cfg = OctreeConfig()
    assert certain == math.ceil(-cfg.prior / cfg.psi)  # 3: the prior's weight in certain hits
    assert noisy > 3 * certain


def test_hits_scattered_by_noise_along_the_ray_occupy_nothing():
    """Twenty views of one surface 2 voxels of noise deep: no voxel gets enough consistent weight
    (and rays that land behind clear the voxels in front); with certain hits the same depths
    leave a thick trail of occupied voxels, the tail the model exists to remove."""
    rng = np.random.default_rng(0)
    depths = Z + 2 * RES * rng.standard_normal(20)
    weighted = SemanticOctree(OctreeConfig(resolution=RES))
    certain = SemanticOctree(OctreeConfig(resolution=RES, prior=0.0))
    for z in depths:
        weighted.insert_scan(one_ray(float(z), SIGMA_2VOX))
        certain.insert_scan(one_ray(float(z), 0.0))
    assert len(occupied_along_axis(weighted)) <= 1
    assert len(occupied_along_axis(certain)) >= 3


def test_hit_weight_is_the_chance_of_the_surface_in_the_voxel():
    z = np.array([0.1, 0.2, 0.4])
    w = hit_weight(z, SIGMA_2VOX, RES)
    assert np.all(np.diff(w) < 0) and np.all((w > 0) & (w <= 1))
    sig = SIGMA_2VOX * 0.4**2
    assert w[2] == pytest.approx(RES / (math.sqrt(2 * math.pi) * sig), rel=0.03)  # wide noise: res / (sqrt(2 pi) sigma)
    assert np.all(hit_weight(z, 0.0, RES) == 1.0)


def test_chord_weight_counts_where_the_endpoint_sits_in_its_voxel():
    """Mid-voxel on a ray along an axis the chord weight is the centre formula's; an endpoint just
    inside the voxel's back face is about as likely the next voxel's surface, and weighs less; a
    ray that only clips a corner of the voxel has a short chord there, and weighs less still; a
    sharp sensor gives 1."""
    from services.semantics.mapper.rays import chord_weight

    R, t = np.eye(3), np.zeros(3)  # camera frame = world frame
    cam = np.array([[0.0015, 0.0015, Z], [0.0015, 0.0015, 0.4018], [0.3992, 0.3992, 0.4018]])
    idx = np.floor(cam / RES).astype(np.int32)
    assert (idx[:, 2] == 133).all() and (idx[2, :2] == 133).all()  # each in a voxel [0.399, 0.402] deep
    sig = SIGMA_2VOX / 4  # half a voxel of noise at Z
    w = chord_weight(cam, R, t, idx, sig, RES)
    assert w[0] == pytest.approx(hit_weight(np.array([Z]), sig, RES)[0], rel=1e-6)
    assert w[1] < 0.8 * w[0] and w[2] < 0.5 * w[1]
    assert chord_weight(cam[:2], R, t, idx[:2], sig / 50, RES) == pytest.approx([1.0, 1.0])


def test_binary_configuration_keeps_octomaps_model():
    assert OctreeConfig.binary().prior == 0.0
    tree = SemanticOctree(OctreeConfig.binary(resolution=RES))
    scan = Scan(np.array([[Z]], np.float32), 100.0, 100.0, 0.0, 0.0, pose())
    tree.insert_scan(scan)
    assert occupied_along_axis(tree) == [int(Z / RES)]  # one hit occupies, as in OctoMap


def test_the_stored_observation_carries_the_noise_model():
    """Re-integration must weight the hits as the first fusion did: the observation keeps
    sigma_d / (f B) of the frame it was fused with."""
    w, h = 40, 30
    fx, fy, cx, cy = intrinsics(w, h)
    m = Mapper(MapperConfig(), epoch=1)
    depth = np.full((h, w), 0.3, np.float32)
    frame = Frame(seq=0, stamp_ns=0, intrinsics=Intrinsics(fx, fy, cx, cy, w, h), depth_scale=10000.0,
                  depth=np.round(depth * 10000).astype(np.uint16))
    labels = Labels(seq=0, stamp_ns=0, classes=list(SEGMENTER_CLASSES),
                    index=np.full((h, w), SEGMENTER_CLASSES.index("leaves"), np.uint8),
                    confidence=np.full((h, w), 0.95, np.float32))
    m.on_frame(frame), m.on_labels(labels), m.on_pose(Pose(seq=0, stamp_ns=0, T_world_camera=pose()))
    obs = m.store.items[0]
    art = m.cfg.fusion.artifacts
    assert obs.sigma_per_m2 == pytest.approx(art.subpixel_sigma_px / (math.sqrt(fx * fy) * art.baseline_m))
    assert obs.scan().sigma_per_m2 == obs.sigma_per_m2


def test_bad_noise_model_is_one_clear_error():
    with pytest.raises(ScanError, match="sigma_per_m2"):
        one_ray(Z, -1.0)
    with pytest.raises(ScanError, match="sigma_per_m2"):
        one_ray(Z, float("nan"))


def test_a_depth_averaged_over_views_counts_as_less_noisy():
    """A pixel whose depth averages n views (the temporal filter's count) has sigma_z / sqrt(n):
    its hit weighs as a sensor with that noise; an unconfirmed pixel keeps one frame's weight."""
    z = np.array([0.2, 0.4])
    np.testing.assert_allclose(hit_weight(z, SIGMA_2VOX, RES, np.array([4, 4])), hit_weight(z, SIGMA_2VOX / 2, RES))
    np.testing.assert_allclose(hit_weight(z, SIGMA_2VOX, RES, np.array([1, 0])), hit_weight(z, SIGMA_2VOX, RES))

    def scans_to_occupy(views: int) -> int:
        tree = SemanticOctree(OctreeConfig(resolution=RES))
        for n in range(1, 60):
            scan = one_ray(Z, SIGMA_2VOX)
            scan.views = np.array([[views]], np.uint8)
            tree.insert_scan(scan)
            if occupied_along_axis(tree):
                return n
        return 0

    assert 0 < scans_to_occupy(8) < scans_to_occupy(1)
    with pytest.raises(ScanError):
        Scan(np.zeros((2, 2), np.float32), 100.0, 100.0, 0.0, 0.0, pose(), views=np.ones((3, 2), np.uint8))
