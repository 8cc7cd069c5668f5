"""The whole offline chain: a data-set folder -> segment -> map build -> map eval -> plan.

Once on a small folder written by the simulator's exporter (ground-truth poses, labels and a
labelled cloud), once on the ICL-NUIM living-room cut in shared/datasets (Open3D layout, no
intrinsics.json, no labels; skipped where absent).
"""

from __future__ import annotations

import json

import numpy as np

from datasets_fixtures import LIVINGROOM_K, livingroom_or_skip, stembot


def _traversable(snapshot):
    from services.semantics.mapper.evaluate import occupied_voxels
    from services.semantics.mapper.files import load_snapshot

    s = load_snapshot(str(snapshot))
    pts, names = occupied_voxels(s.keys, s.logodds, s.resolution, s.classes)
    return pts[names == "traversable"]


def test_chain_on_an_exported_folder(tmp_path, capsys):
    data, seg, snap = tmp_path / "olea_tum", tmp_path / "seg", tmp_path / "olea.msgpack"
    rc, text, _ = stembot(capsys, "sim", "export", "--plant", "olea", "--frames", 6, "--out", data)
    assert rc == 0 and (data / "cloud.ply").is_file() and (data / "labels").is_dir()

    rc, text, err = stembot(capsys, "segment", "--source", f"tum:{data}", "--backend", "geometric",
                            "--out", seg, "--gt", data / "labels", "--json")
    assert rc == 0, err
    iou = json.loads(text)
    assert iou["frames"] == 6 and iou["iou_traversable"] > 0.5 and iou["iou_obstacle"] > 0.5

    rc, text, err = stembot(capsys, "map", "build", "--source", f"tum:{data}", "--labels", seg / "labels",
                            "--set", "fusion.min_confidence=0.5", "--out", snap, "--ply", tmp_path / "olea.ply")
    assert rc == 0, err
    assert "ground-truth poses" in text and "6 of 6 frames fused" in text

    rc, text, err = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", data / "cloud.ply", "--json")
    rows = {r["category"]: r for r in json.loads(text)}
    # olea's leaves are 0.35 m and more away: under the noise-weighted hits and the hit limit (a
    # pixel whose depth noise exceeds a voxel only clears free space; docs/mapper.md) six frames
    # of them make a few tens of obstacle voxels, not hundreds; more views make more
    assert rc == 0 and rows["traversable"]["voxels"] > 100 and rows["obstacle"]["voxels"] > 20
    assert rows["all"]["median_mm"] < 4.0 and rows["traversable"]["median_mm"] < 4.0  # about one 3 mm voxel

    trav = _traversable(snap)
    stem = trav[np.hypot(trav[:, 0], trav[:, 1]) < 0.03]  # the main stem of olea stands on the z axis
    start = stem[np.argmin(np.abs(stem[:, 2] - 0.2))]
    goal = stem[np.argmin(np.abs(stem[:, 2] - 0.28))]
    rc, text, err = stembot(capsys, "plan", "--snapshot", snap, "--start", *start, "--goal", *goal,
                            "--plot", "", "--json")
    assert rc == 0, text + err
    plan = json.loads(text)
    assert plan["status"] == "found" and "UP" in plan["primitives"]
    assert np.linalg.norm(np.array(plan["path"][-1]) - goal) < 0.02


def _depth_cloud(root, names, k, scale, poses, stride=2):
    """Ground-truth points: the depth images back-projected with the trajectory (label 3, other)."""
    import cv2

    fx, fy, cx, cy = k
    out = []
    for name, T in zip(names, poses):
        d = cv2.imread(str(root / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)[::stride, ::stride] / scale
        v, u = np.nonzero(d > 0)
        z = d[v, u]
        p = np.column_stack([(u * stride - cx) * z / fx, (v * stride - cy) * z / fy, z, np.ones_like(z)])
        out.append((p @ T.T)[:, :3])
    return np.concatenate(out)


def test_chain_on_the_living_room(tmp_path, capsys):
    from common.datasets import open_folder
    from services.semantics.mapper.files import write_ply

    root = livingroom_or_skip()
    seg, snap = tmp_path / "seg", tmp_path / "room.msgpack"
    rc, _, err = stembot(capsys, "segment", "--source", f"tum:{root}", "--out", seg)
    assert rc == 2 and "unknown intrinsics" in err  # no intrinsics.json: the flag is needed
    rc, text, err = stembot(capsys, "segment", "--source", f"tum:{root}", "--intrinsics", LIVINGROOM_K,
                            "--every", 105, "--set", "geometric.max_depth_m=4.0", "--out", seg)
    assert rc == 0, err
    assert len(list((seg / "labels").iterdir())) == 3 and "segment (geometric) 3/3 frames" in err

    rc, text, err = stembot(capsys, "map", "build", "--source", f"tum:{root}", "--intrinsics", LIVINGROOM_K,
                            "--labels", seg / "labels", "--every", 105, "--set", "resolution=0.02",
                            "--set", "max_range=4.0", "--set", "fusion.min_confidence=0",
                            # three views of a room 1-4 m away (sigma_z ~ 2 voxels at 2 m) are too few
                            # for noise-weighted hits to occupy voxels (docs/mapper.md): OctoMap's model here
                            "--set", "fusion.noise_weighted_hits=false", "--set", "fusion.max_hit_sigma_voxels=0",
                            "--set", "octree.prior=0", "--out", snap)
    assert rc == 0, err
    assert "ground-truth poses" in text and "3 of 3 frames fused" in text  # trajectory.log

    folder = open_folder(root, default_intrinsics=True)
    idx = list(range(0, len(folder), 105))
    cloud = _depth_cloud(root, [folder.names[i] for i in idx], (525, 525, 319.5, 239.5), 1000.0,
                         [folder.ground_truth[i][1] for i in idx])
    write_ply(str(tmp_path / "room.ply"), cloud, np.full(len(cloud), 3))
    rc, text, _ = stembot(capsys, "map", "eval", "--snapshot", snap, "--gt", tmp_path / "room.ply", "--json")
    rows = {r["category"]: r for r in json.loads(text)}
    assert rc == 0 and rows["all"]["voxels"] > 200
    assert rows["all"]["median_mm"] < 12.0  # measured 6.8: voxel centres within half a 2 cm voxel of the surface

    trav = _traversable(snap)
    assert len(trav) > 10
    rc, text, err = stembot(capsys, "plan", "--snapshot", snap, "--start", *trav[0], "--goal", *trav[-1],
                            "--plot", "", "--json")
    assert rc in (0, 1), err  # found or not on a room's "stems", but a plan answer, not an error
    assert (json.loads(text)["status"] == "found") == (rc == 0)
