"""The one reader of data-set folders and recordings (common.datasets): format, errors, writer."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from common.datasets import (DatasetError, LabelFolder, Progress, match_poses, mcap_frames, open_folder, open_mcap,
                             open_source, read_trajectory, tum_line)
from common.messages import Frame, Intrinsics, Pose
from common.recording import McapRecorder

from datasets_fixtures import sim_folder, sim_folder_master  # noqa: F401  (fixtures)


def test_exported_folder_reads_back_exactly(sim_folder):
    from sim.sequence import climb_sequence

    f = open_folder(sim_folder)
    assert f.layout == "tum" and len(f) == 6 and f.has_labels and f.intrinsics_from == "intrinsics.json"
    assert f.depth_scale == 5000.0 and f.depth_scale_from == "intrinsics.json"
    sims = list(climb_sequence("olea", 6, 424, 240, 0))
    k = json.loads((sim_folder / "intrinsics.json").read_text())
    assert set(k) == {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
    assert f.intrinsics.fx == pytest.approx(sims[0].intrinsics.fx) and f.intrinsics.width == 424
    for i, s in enumerate(sims):
        fr = f.frame(i)
        assert isinstance(fr, Frame) and fr.seq == i and abs(fr.stamp_ns - s.stamp_ns) < 1000
        assert np.max(np.abs(fr.depth_m() - s.depth.astype(np.float32) / s.depth_scale)) <= 1.01 / 5000
        assert np.array_equal(fr.rgb, s.rgb)
        assert np.array_equal(f.labels(i), s.labels)
    T = match_poses([s.stamp_ns for s in sims], f.ground_truth)
    assert all(np.allclose(a, s.T_world_camera, atol=1e-6) for a, s in zip(T, sims))


def test_flags_override_intrinsics_and_scale(sim_folder):
    f = open_folder(sim_folder, intrinsics=(100.0, 101.0, 50.0, 40.0), depth_scale=10000.0)
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.width) == (100.0, 101.0, 424)
    assert f.intrinsics_from == "flags" and f.depth_scale == 10000.0
    (sim_folder / "intrinsics.json").unlink()
    with pytest.raises(DatasetError, match="unknown intrinsics.*--intrinsics"):
        open_folder(sim_folder)
    assert open_folder(sim_folder, (100.0, 100.0, 212.0, 120.0)).depth_scale == 5000.0  # TUM's default
    assert open_folder(sim_folder, default_intrinsics=True).intrinsics.fx == pytest.approx(525 * 424 / 640)


@pytest.mark.parametrize("damage, match", [
    ("no-dir", "does not exist"),
    ("no-depth-txt", "neither depth.txt"),
    ("missing-image", "listed image.*missing"),
    ("8-bit-depth", "16-bit single-channel.*8-bit"),
    ("bad-intrinsics", "bad intrinsics.*missing fy"),
    ("wrong-size-intrinsics", "intrinsics.json says 640x480"),
    ("labels-missing", "labels has 5 PNGs for 6 depth images"),
    ("labels-16-bit", "label images must be 8-bit"),
    ("bad-list-line", "expected 'timestamp path'"),
    ("bad-groundtruth", "expected 8 numbers"),
])
def test_malformed_folders_fail_clearly(sim_folder, damage, match):
    names = sorted(p.name for p in (sim_folder / "depth").iterdir())
    root = sim_folder
    if damage == "no-dir":
        root = sim_folder / "nowhere"
    elif damage == "no-depth-txt":
        (sim_folder / "depth.txt").unlink()
        for p in (sim_folder / "depth").iterdir():
            p.unlink()
        (sim_folder / "depth").rmdir()
    elif damage == "missing-image":
        (sim_folder / "rgb" / names[2]).unlink()
    elif damage == "8-bit-depth":
        cv2.imwrite(str(sim_folder / "depth" / names[0]), np.zeros((240, 424), np.uint8))
    elif damage == "bad-intrinsics":
        (sim_folder / "intrinsics.json").write_text(json.dumps({"fx": 1.0, "cx": 1, "cy": 1}))
    elif damage == "wrong-size-intrinsics":
        k = json.loads((sim_folder / "intrinsics.json").read_text())
        (sim_folder / "intrinsics.json").write_text(json.dumps(dict(k, width=640, height=480)))
    elif damage == "labels-missing":
        (sim_folder / "labels" / names[3]).unlink()
    elif damage == "labels-16-bit":
        cv2.imwrite(str(sim_folder / "labels" / names[1]), np.ones((240, 424), np.uint16))
    elif damage == "bad-list-line":
        (sim_folder / "rgb.txt").write_text("1.0\n")
    elif damage == "bad-groundtruth":
        (sim_folder / "groundtruth.txt").write_text("1.0 2 3\n")
    with pytest.raises(DatasetError, match=match):
        f = open_folder(root)
        for i in range(len(f)):
            f.frame(i)
            f.labels(i)


def test_label_folder_checks_counts(sim_folder, tmp_path):
    lf = LabelFolder(sim_folder)  # a data-set folder holding labels/ is accepted too
    assert lf.path == sim_folder / "labels" and lf.count == 6
    with pytest.raises(DatasetError, match="6 label PNGs for 7 frames.*missing, first nope.png"):
        lf.check(open_folder(sim_folder).names + ["nope"])
    with pytest.raises(DatasetError, match="does not exist"):
        LabelFolder(tmp_path / "none")


def _frame(seq, w=32, h=24):
    return Frame(seq=seq, stamp_ns=1_000_000_000 + seq * 33_000_000,
                 intrinsics=Intrinsics(fx=30, fy=30, cx=15.5, cy=11.5, width=w, height=h),
                 depth_scale=10000.0, depth=np.full((h, w), 1000 + seq, np.uint16), rgb=np.full((h, w, 3), seq, np.uint8))


def test_mcap_frames_and_truth(tmp_path):
    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as rec:
        for k, i in enumerate((0, 1, 2, 1, 3)):  # a repeated (older) frame is skipped, as SLAM would
            f = _frame(i)
            rec.add("stembot/r1/camera/rgbd", f.encode(), log_time_ns=10 + k)
            rec.add("stembot/r1/sim/truth", Pose(seq=i, stamp_ns=f.stamp_ns, T_world_camera=np.eye(4)).encode(),
                    log_time_ns=10 + k)
        rec.add("stembot/r1/camera/rgbd", b"junk", log_time_ns=99)
    bad = []
    assert [f.seq for f in mcap_frames(path, on_bad=bad.append)] == [0, 1, 2, 3] and len(bad) == 1
    assert [f.seq for f in mcap_frames(path, increasing=False)] == [0, 1, 2, 1, 3]
    src = open_source(f"mcap:{path}")
    assert len(src) == 4 and len(src.ground_truth) == 5
    names = [n for n, _, _ in src.items(every=2)]
    assert names == ["1.000000", "1.066000"]
    with pytest.raises(DatasetError, match="does not exist"):
        open_mcap(tmp_path / "none.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"not an mcap")
    with pytest.raises(DatasetError):
        open_mcap(tmp_path / "empty.mcap")
    with pytest.raises(DatasetError, match="tum:DIR.*mcap:FILE"):
        open_source("folder")


def test_trajectory_lines_round_trip(tmp_path):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    poses = []
    for i in range(5):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        poses.append((1_700_000_000_123_456_789 + i, T))
    (tmp_path / "t.txt").write_text("\n".join(tum_line(s, T) for s, T in poses) + "\n")
    back = read_trajectory(tmp_path / "t.txt")
    assert [s for s, _ in back] == [s for s, _ in poses]  # exact ns, no float rounding
    assert all(np.allclose(a, b, atol=1e-8) for (_, a), (_, b) in zip(back, poses))
    assert match_poses([poses[2][0] + 5_000_000], back)[0] is not None
    assert match_poses([poses[2][0] + 50_000_000], back)[0] is None


def test_progress_counter_lines():
    import io

    s = io.StringIO()
    p = Progress("fused", 20, stream=s)
    for _ in range(20):
        p.step()
    p.done()
    lines = s.getvalue().splitlines()
    assert lines[-1] == "fused 20/20 frames" and len(lines) == 10
