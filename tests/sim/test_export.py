import json

import cv2
import numpy as np
import open3d as o3d

from common.datasets import read_trajectory, write_trajectory
from common.se3 import make_T
from sim.export import export_ground_truth, write_tum_rgbd
from sim.sequence import climb_sequence


def test_tum_trajectory_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    poses = [make_T(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3)) for _ in range(5)]
    stamps = [1_700_000_000_000_000_000 + i * 33_333_333 for i in range(5)]
    assert write_trajectory(tmp_path / "t.txt", zip(stamps, poses)) == 5
    back = read_trajectory(tmp_path / "t.txt")
    assert np.allclose([T for _, T in back], np.array(poses), atol=1e-7)
    assert [s for s, _ in back] == stamps  # seconds with 9 decimals: nanoseconds survive


def test_climb_sequence_frames_and_ground_truth():
    frames = list(climb_sequence("bench_junction90", 6, seed=1, background=None))
    assert [f.seq for f in frames] == list(range(6))
    stamps = [f.stamp_ns for f in frames]
    assert all(b - a == 33_333_333 or abs(b - a - 33_333_333) < 10 for a, b in zip(stamps, stamps[1:]))
    f = frames[-1]
    assert f.rgb.shape == (240, 424, 3) and f.depth.dtype == np.uint16 and f.depth_scale == 10000.0
    assert np.allclose(f.T_world_camera, f.T_world_body @ f.T_body_camera)
    assert (f.labels == 1).any()
    moved = np.linalg.norm(frames[-1].T_world_camera[:3, 3] - frames[0].T_world_camera[:3, 3])
    assert 0.0005 < moved < 0.01  # ~1.5 cm/s for 5 frames at 30 Hz
    again = list(climb_sequence("bench_junction90", 6, seed=1, background=None))
    assert all(np.array_equal(a.depth, b.depth) and np.array_equal(a.T_world_camera, b.T_world_camera)
               for a, b in zip(frames, again))


def test_tum_rgbd_folder(tmp_path):
    n = write_tum_rgbd(tmp_path, climb_sequence("dracaena", 4, seed=0))
    assert n == 4
    rgb = [l.split() for l in (tmp_path / "rgb.txt").read_text().splitlines() if not l.startswith("#")]
    depth = [l.split() for l in (tmp_path / "depth.txt").read_text().splitlines() if not l.startswith("#")]
    gt = [l.split() for l in (tmp_path / "groundtruth.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(rgb) == len(depth) == len(gt) == 4
    assert all(len(g) == 8 for g in gt)
    intr = json.loads((tmp_path / "intrinsics.json").read_text())
    assert set(intr) == {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}  # exactly the folder format
    assert intr["depth_scale"] == 5000.0 and intr["width"] == 424
    for (ts, path), (ts2, dpath) in zip(rgb, depth):
        assert ts == ts2
        d = cv2.imread(str(tmp_path / dpath), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == (240, 424)
        lab = cv2.imread(str(tmp_path / "labels" / dpath.split("/")[1]), cv2.IMREAD_UNCHANGED)
        assert lab.shape == (240, 424) and set(np.unique(lab)) <= {0, 1, 2, 3}
        assert cv2.imread(str(tmp_path / path)).shape == (240, 424, 3)
        valid = d > 0
        assert valid.any() and d[valid].max() <= 0.5 * 5000 + 1
    # Depth converted from the D405's 0.1 mm to TUM's 0.2 mm units.
    fr = next(climb_sequence("dracaena", 1, seed=0))
    d0 = cv2.imread(str(tmp_path / depth[0][1]), cv2.IMREAD_UNCHANGED)
    assert np.max(np.abs(d0.astype(int) - np.rint(fr.depth / 2.0).astype(int))) <= 1


def test_ground_truth_ply(tmp_path, olea):
    paths = export_ground_truth(olea, tmp_path, n_points=5000)
    pc = o3d.t.io.read_point_cloud(str(paths["cloud"]))
    assert pc.point.positions.shape[0] == 5000
    lab = pc.point["label"].numpy().ravel()
    assert set(np.unique(lab)) == {1, 2, 3}
    text = paths["skeleton"].read_bytes()
    header = text[: text.index(b"end_header")].decode()
    assert "element edge" in header and "property float radius" in header
    n_vert = int(header.split("element vertex ")[1].split()[0])
    assert n_vert == sum(len(s.points) for s in olea.skeleton.segments)


def test_exported_folder_is_what_the_offline_reader_reads(tmp_path):
    """The exporter writes the project's one folder format (common.datasets, docs/datasets.md)."""
    from common.datasets import open_folder

    frames = list(climb_sequence("dracaena", 3, seed=2, background=None))
    ticks = []
    assert write_tum_rgbd(tmp_path, frames, depth_scale=10000.0, progress=lambda: ticks.append(1)) == 3
    assert len(ticks) == 3
    f = open_folder(tmp_path)
    assert len(f) == 3 and f.has_labels and f.depth_scale == 10000.0 and f.intrinsics_from == "intrinsics.json"
    for i, fr in enumerate(frames):
        got = f.frame(i, with_rgb=True)
        assert np.array_equal(got.depth, fr.depth) and np.array_equal(got.rgb, fr.rgb)  # D405 units kept
        assert np.array_equal(f.labels(i), fr.labels)
        assert np.allclose(f.ground_truth[i][1], fr.T_world_camera, atol=1e-7)
        assert abs(f.ground_truth[i][0] - fr.stamp_ns) < 1000
