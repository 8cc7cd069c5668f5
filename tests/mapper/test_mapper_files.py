"""Snapshot files, PLY files, the Chamfer evaluation and the ``stembot map`` commands."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import pose
from test_mapper_sharing import messages

from common.messages import MapSnapshot
from services.semantics.mapper.config import MapperConfig, OctreeConfig
from services.semantics.mapper.evaluate import occupied_voxels, one_way_chamfer
from services.semantics.mapper.files import (MapFileError, load_snapshot, parse_ply, ply_bytes, read_ply,
                                             save_snapshot, write_ply)
from services.semantics.mapper.mapper import Mapper

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def snap() -> MapSnapshot:
    m = Mapper(MapperConfig(octree=OctreeConfig(resolution=0.004)), epoch=11)
    f, p, lab = messages(0, pose())
    m.on_frame(f), m.on_labels(lab), m.on_pose(p)
    return m.snapshot()


@pytest.mark.parametrize("ext", [".msgpack", ".npz"])
def test_snapshot_files_round_trip(tmp_path, snap, ext):
    path = str(tmp_path / f"map{ext}")
    save_snapshot(path, snap)
    back = load_snapshot(path)
    assert (back.epoch, back.seq, back.resolution, back.classes) == (snap.epoch, snap.seq, snap.resolution, snap.classes)
    assert np.array_equal(back.keys, snap.keys) and np.array_equal(back.logodds, snap.logodds)


def test_bad_snapshot_files_raise_one_error(tmp_path):
    bad = tmp_path / "x.msgpack"
    bad.write_bytes(b"\x81\xa3abc")
    for path in (str(bad), str(tmp_path / "missing.npz"), str(tmp_path / "x.txt")):
        with pytest.raises(MapFileError):
            load_snapshot(path)


def test_ply_round_trip_binary_and_ascii(tmp_path):
    pts = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    lab = np.arange(50) % 3 + 1
    path = str(tmp_path / "a.ply")
    write_ply(path, pts, lab)
    v = read_ply(path)
    assert np.array_equal(np.column_stack([v["x"], v["y"], v["z"]]), pts)
    assert v["label"].tolist() == lab.tolist()
    assert (np.column_stack([v["red"], v["green"], v["blue"]])[lab == 1] == [40, 170, 60]).all()
    text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n" \
           "property int label\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n" \
           "0 0 0 1\n1 2 3 2\n"
    a = parse_ply(text.encode())
    assert a["y"].tolist() == [0, 2] and a["label"].tolist() == [1, 2]
    with pytest.raises(MapFileError):
        parse_ply(b"not a ply")
    with pytest.raises(MapFileError):
        parse_ply(ply_bytes(pts, lab)[:-10])  # truncated


def test_one_way_chamfer_on_known_offsets():
    gt = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    gl = np.array([1, 2, 3])
    pts = np.array([[0, 0, 0.002], [1, 0, 0.004], [0, 1, 0.006]])
    names = np.array(["traversable", "obstacle", "obstacle"], dtype=object)
    rows = {r.category: r for r in one_way_chamfer(pts, names, gt, gl)}
    # "all" compares with the plant (labels 1 and 2): the third point's nearest plant point is 1 m off
    np.testing.assert_allclose(rows["traversable"].mean_mm, 2.0)
    # obstacle voxels compare with leaf points only (label 2): the second is far from (1, 0, 0)
    np.testing.assert_allclose(rows["obstacle"].median_mm, (4.0 + np.sqrt(1000**2 + 1000**2 + 6**2)) / 2)
    assert rows["all"].voxels == 3 and rows["traversable"].voxels == 1


def test_p95_is_the_tail_that_the_mean_and_median_hide():
    gt = np.zeros((1, 3))
    d = np.r_[np.full(90, 0.001), np.full(10, 0.05)]  # 10 % of the voxels 5 cm off
    pts = np.column_stack([d, np.zeros(100), np.zeros(100)])
    (row,) = one_way_chamfer(pts, np.array(["obstacle"] * 100, dtype=object), gt, None)
    assert row.median_mm == 1.0 and row.p95_mm == 50.0 and 5.0 < row.mean_mm < 6.0


def test_eval_on_the_analytic_scene_is_within_a_voxel(snap):
    pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
    # ground truth: dense samples of the stem cylinder and the leaf plate of the test scene
    t = np.linspace(0, 2 * np.pi, 400)
    y = np.linspace(-0.2, 0.2, 400)
    tt, yy = np.meshgrid(t, y)
    stem = np.stack([0.01 + 0.008 * np.cos(tt), yy, 0.12 + 0.008 * np.sin(tt)], -1).reshape(-1, 3)
    rows = {r.category: r for r in one_way_chamfer(pts, names, stem, np.ones(len(stem), int))}
    assert rows["traversable"].voxels > 20
    assert rows["traversable"].median_mm < 0.004 * 1e3 * np.sqrt(3) / 2 + 0.1


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", "map", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)


def test_map_commands(tmp_path, snap):
    path = str(tmp_path / "m.msgpack")
    save_snapshot(path, snap)
    out = _cli("info", "--snapshot", path)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["voxels"] == len(snap.keys) and info["by_class"]["traversable"] > 0
    ply = str(tmp_path / "m.ply")
    assert _cli("export", "--snapshot", path, "--ply", ply).returncode == 0
    v = read_ply(ply)
    assert set(np.unique(v["label"])) <= {1, 2} and len(v["x"]) == sum(info["by_class"][c] for c in snap.classes)
    gt = str(tmp_path / "gt.ply")
    write_ply(gt, np.column_stack([v["x"], v["y"], v["z"]]) + [0, 0, 0.001], v["label"])
    out = _cli("eval", "--snapshot", path, "--gt", gt, "--json")
    assert out.returncode == 0, out.stderr
    rows = {r["category"]: r for r in json.loads(out.stdout)}
    assert set(rows) == {"all", "traversable", "obstacle"}
    np.testing.assert_allclose(rows["all"]["mean_mm"], 1.0, atol=1e-3)
    np.testing.assert_allclose(rows["all"]["p95_mm"], 1.0, atol=1e-3)
    out = _cli("eval", "--snapshot", path, "--gt", gt)
    assert out.returncode == 0, out.stderr
    header, first = out.stdout.splitlines()[1:3]
    cols = header.replace("mean mm", "mean").replace("median mm", "median").replace("p95 mm", "p95") \
        .replace("std mm", "std").split()
    assert cols[:6] == ["category", "voxels", "mean", "median", "p95", "std"]  # p95 beside mean and median
    assert float(first.split()[cols.index("p95")]) == 1.0
    out = _cli("eval", "--snapshot", str(tmp_path / "none.npz"), "--gt", gt)
    assert out.returncode == 2 and "does not exist" in out.stderr
    assert "stembot map build" in _cli("--help").stdout
