"""The offline commands on data-set folders and recordings: segment, map build / eval, plan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.messages import Frame, Pose
from common.recording import McapRecorder

from datasets_fixtures import sim_folder, sim_folder_master, stembot  # noqa: F401  (fixtures)


def test_segment_writes_pngs_and_scores_against_ground_truth(sim_folder, tmp_path, capsys):
    import cv2

    out = tmp_path / "seg"
    rc, text, err = stembot(capsys, "segment", "--source", f"tum:{sim_folder}", "--backend", "colour",
                            "--out", out, "--gt", sim_folder / "labels")
    assert rc == 0, err
    names = sorted(p.name for p in (sim_folder / "depth").iterdir())
    assert sorted(p.name for p in (out / "labels").iterdir()) == names
    assert sorted(p.name for p in (out / "confidence").iterdir()) == names
    lab = cv2.imread(str(out / "labels" / names[0]), cv2.IMREAD_UNCHANGED)
    conf = cv2.imread(str(out / "confidence" / names[0]), cv2.IMREAD_UNCHANGED)
    assert lab.dtype == np.uint8 and lab.shape == (240, 424) and set(np.unique(lab)) <= {0, 1, 2, 3}
    assert conf.dtype == np.uint16 and conf.shape == (240, 424) and conf.max() > 0
    assert "IoU traversable" in text and "IoU obstacle" in text
    summary = json.loads((out / "segment.json").read_text())
    assert summary["frames"] == 6 and 0.3 < summary["iou_obstacle"] <= 1.0
    assert "segment (colour) 6/6 frames" in err  # progress on stderr
    # its own output as ground truth: a perfect score
    rc, text, _ = stembot(capsys, "segment", "--source", f"tum:{sim_folder}", "--backend", "colour",
                          "--out", tmp_path / "again", "--gt", out, "--json")
    row = json.loads(text)
    assert rc == 0 and row["iou_obstacle"] == 1.0 and row["iou_traversable"] == 1.0


def test_segment_errors_are_clear(sim_folder, tmp_path, capsys):
    names = sorted(p.name for p in (sim_folder / "labels").iterdir())
    (sim_folder / "labels" / names[0]).rename(tmp_path / "moved.png")
    rc, _, err = stembot(capsys, "segment", "--source", f"tum:{sim_folder}", "--out", tmp_path / "s")
    assert rc == 2 and "labels has 5 PNGs for 6 depth images" in err
    rc, _, err = stembot(capsys, "segment", "--source", f"tum:{tmp_path}", "--out", tmp_path / "s")
    assert rc == 2 and "neither depth.txt" in err
    rc, _, err = stembot(capsys, "segment", "--source", f"tum:{sim_folder}", "--intrinsics", "1,2", "--out", tmp_path)
    assert rc == 2 and "FX,FY,CX,CY" in err
    rc, _, err = stembot(capsys, "segment", "--source", "mcap:/no/such.mcap", "--out", tmp_path / "s")
    assert rc == 2 and "does not exist" in err
    rc, _, err = stembot(capsys, "segment", "--source", "tum:/no/such", "--backend", "nope", "--out", tmp_path)
    assert rc == 2


def test_map_build_needs_poses_and_labels(sim_folder, tmp_path, capsys):
    (sim_folder / "groundtruth.txt").unlink()
    rc, _, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--out", tmp_path / "m.npz")
    assert rc == 2 and "--poses" in err and "--slam" in err
    import shutil

    shutil.rmtree(sim_folder / "labels")
    rc, _, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--out", tmp_path / "m.npz")
    assert rc == 2 and "--labels DIR" in err and "--segmenter" in err
    rc, _, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--labels", tmp_path,
                         "--out", tmp_path / "m.npz")
    assert rc == 2 and "holds no PNG" in err


def test_map_build_from_trajectory_file_equals_ground_truth(sim_folder, tmp_path, capsys):
    """--poses with the folder's own trajectory builds the same map as the default (ground truth),
    bit for bit: both go through the mapper's fusion with the same messages."""
    from services.semantics.mapper.files import load_snapshot

    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    rc, text, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--out", a)
    assert rc == 0 and "6 of 6 frames fused" in text and "fused 6/6 frames" in err
    rc, _, _ = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--poses",
                       sim_folder / "groundtruth.txt", "--out", b, "--every", "2")
    assert rc == 0
    sa, sb = load_snapshot(str(a)), load_snapshot(str(b))
    assert len(sa.keys) > 1000 and 0 < len(sb.keys) < len(sa.keys)
    rc, _, _ = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--poses",
                       sim_folder / "groundtruth.txt", "--out", b)
    sb = load_snapshot(str(b))
    assert np.array_equal(sa.keys, sb.keys) and np.array_equal(sa.logodds, sb.logodds)


def test_offline_fusion_is_the_node_path():
    """OfflineMapper hands the Mapper the node's messages: a lost pose is never fused."""
    from common.datasets import labels_from_ids
    from common.messages import Intrinsics
    from services.semantics.mapper.offline import OfflineMapper

    k = Intrinsics(fx=400, fy=400, cx=15.5, cy=11.5, width=32, height=24)
    ids = np.full((24, 32), 2, np.uint8)
    om = OfflineMapper()
    for seq, T in ((0, np.eye(4)), (1, None)):
        f = Frame(seq=seq, stamp_ns=seq, intrinsics=k, depth_scale=10000.0, depth=np.full((24, 32), 2000, np.uint16))
        om.add(f, T, labels_from_ids(seq, seq, ids))
    assert (om.stats.fused, om.stats.no_pose) == (1, 1)
    snap = om.snapshot()
    # the frame's leaf hits were fused (obstacle above traversable): at 0.2 m and f = 400 px the
    # stereo noise fits in a voxel, so the pixels add hits (a noisier one only clears free space,
    # fusion.max_hit_sigma_voxels; docs/mapper.md)
    assert snap.classes == ["traversable", "obstacle"] and (snap.logodds[:, 1] > snap.logodds[:, 0]).any()


def test_map_build_from_a_recording_with_a_segmenter(sim_folder, tmp_path, capsys):
    from common.datasets import open_folder

    folder = open_folder(sim_folder)
    rec_path = tmp_path / "run.mcap"
    with McapRecorder(rec_path) as rec:
        for i, (stamp, T) in enumerate(folder.ground_truth):
            f = folder.frame(i, with_rgb=True)
            rec.add("stembot/r1/camera/rgbd", f.encode(), log_time_ns=stamp)
            rec.add("stembot/r1/sim/truth", Pose(seq=i, stamp_ns=f.stamp_ns, T_world_camera=T).encode(),
                    log_time_ns=stamp)
    rc, text, err = stembot(capsys, "map", "build", "--source", f"mcap:{rec_path}", "--segmenter", "colour",
                            "--set", "fusion.min_confidence=0.5", "--out", tmp_path / "m.msgpack",
                            "--ply", tmp_path / "m.ply")
    assert rc == 0, err
    assert "ground-truth poses, labels by the colour segmenter; 6 of 6 frames fused" in text
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", tmp_path / "m.msgpack", "--gt",
                          sim_folder / "cloud.ply", "--json")
    rows = {r["category"]: r for r in json.loads(text)}
    assert rows["all"]["voxels"] > 100 and rows["all"]["median_mm"] < 6.0
    # the recording's frames are named by capture time: segment writes them so
    rc, _, _ = stembot(capsys, "segment", "--source", f"mcap:{rec_path}", "--backend", "colour",
                       "--out", tmp_path / "seg", "--gt", sim_folder / "labels")
    assert rc == 0 and len(list((tmp_path / "seg" / "labels").iterdir())) == 6
    # ... and map build finds them by those names
    rc, text, err = stembot(capsys, "map", "build", "--source", f"mcap:{rec_path}", "--labels", tmp_path / "seg",
                            "--set", "fusion.min_confidence=0.5", "--out", tmp_path / "m2.msgpack")
    assert rc == 0 and "6 of 6 frames fused" in text, err


def test_map_eval_takes_any_labelled_ply(sim_folder, tmp_path, capsys):
    from services.semantics.mapper.files import write_ply

    snap = tmp_path / "m.msgpack"
    assert stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--out", snap)[0] == 0
    from services.semantics.mapper.files import read_ply

    v = read_ply(str(sim_folder / "cloud.ply"))
    pts = np.column_stack([v["x"], v["y"], v["z"]])
    lab = v["label"].astype(np.int64)
    write_ply(str(tmp_path / "gt.ply"), pts, lab)  # int32 labels (the exporter writes uchar)
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", tmp_path / "gt.ply")
    assert rc == 0
    lines = {ln.split()[0]: ln.split() for ln in text.splitlines()[2:]}
    assert set(lines) == {"all", "traversable", "obstacle"}
    assert all(float(lines[c][2]) < 10.0 for c in lines)  # mean mm
    # only "other" surfaces (a room): "all" compares with every labelled point
    write_ply(str(tmp_path / "room.ply"), pts, np.full(len(pts), 3))
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", tmp_path / "room.ply", "--json")
    rows = {r["category"]: r for r in json.loads(text)}
    assert np.isfinite(rows["all"]["mean_mm"]) and np.isnan(rows["traversable"]["mean_mm"])
    rc, _, err = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", tmp_path / "nothing.ply")
    assert rc == 2 and "nothing.ply' does not exist" in err
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", "olea", "--samples", "50000")
    assert rc == 0 and "traversable" in text  # a preset still works


def test_plan_snapshot_errors(tmp_path, capsys):
    rc, _, err = stembot(capsys, "plan", "--snapshot", tmp_path / "none.msgpack", "--start", 0, 0, 0, "--goal", 0, 0, 1,
                         "--plot", "")
    assert rc == 2 and "does not exist" in err
    (tmp_path / "bad.msgpack").write_bytes(b"\x01\x02")
    rc, _, err = stembot(capsys, "plan", "--snapshot", tmp_path / "bad.msgpack", "--start", 0, 0, 0, "--goal", 0, 0, 1,
                         "--plot", "")
    assert rc == 2 and "not a map snapshot" in err


def test_segment_is_a_top_level_command(capsys):
    from cli.main import COMMAND_MODULES, build_parser

    assert COMMAND_MODULES["segment"] == "services.semantics.segmenter.cli"
    with pytest.raises(SystemExit):
        build_parser("segment").parse_args(["segment", "--help"])
    assert "stembot segment --source tum:" in capsys.readouterr().out


def test_offline_fusion_equals_direct_insertion():
    """Through the node's path (buffer, Labels with ground-truth ids, Mapper.fuse) the tree is the one
    direct insertion of the same scans builds, voxel for voxel."""
    from common.datasets import labels_from_ids
    from services.semantics.mapper.config import MapperConfig
    from services.semantics.mapper.mapper import Mapper
    from services.semantics.mapper.offline import build_map
    from services.semantics.mapper.rays import Scan
    from sim.sequence import climb_sequence

    frames = list(climb_sequence("dracaena", n_frames=2, seed=0))
    direct = Mapper(MapperConfig(), epoch=0)
    lut = np.full(256, -1, np.int8)
    lut[1], lut[2] = 0, 1
    for f in frames:
        k = f.intrinsics
        # the mapper's depth preprocessing (artifacts, noise: docs/mapper.md) is part of its path
        depth, classes = direct.buffer.preprocess(f.depth, f.depth_scale, (k.fx, k.fy, k.cx, k.cy), f.T_world_camera,
                                                  lut[f.labels])
        direct.tree.insert_scan(Scan(depth.astype(np.float32) / np.float32(f.depth_scale), k.fx, k.fy, k.cx, k.cy,
                                     f.T_world_camera, classes, f.seq,
                                     direct.buffer.preprocess.sigma_per_m2(k.fx, k.fy)), changes=False)
    om = build_map((Frame(seq=f.seq, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics, depth_scale=f.depth_scale,
                          depth=f.depth), f.T_world_camera, labels_from_ids(f.seq, f.stamp_ns, f.labels))
                   for f in frames)
    a, b = direct.snapshot(), om.snapshot()
    ia, ib = np.lexsort(a.keys.T), np.lexsort(b.keys.T)
    assert len(a.keys) > 10_000 and np.array_equal(a.keys[ia], b.keys[ib])
    assert np.array_equal(a.logodds[ia], b.logodds[ib])


def test_map_build_with_offline_slam(sim_folder, tmp_path, capsys):
    snap = tmp_path / "slam.msgpack"
    rc, text, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--slam", "fast",
                            "--out", snap)
    assert rc == 0, err
    assert "poses by SLAM (fast)" in text and "SLAM (fast, d405)" in err  # close range: the d405 preset
    fused = int(text.split(" of 6 frames fused")[0].split()[-1])
    assert fused >= 5
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", sim_folder / "cloud.ply", "--json")
    rows = {r["category"]: r for r in json.loads(text)}
    assert rows["all"]["median_mm"] < 4.0  # anchored at the first ground-truth pose: the map lands on the plant
    rc, _, err = stembot(capsys, "map", "build", "--source", f"tum:{sim_folder}", "--slam", "nope", "--out", snap)
    assert rc == 2
