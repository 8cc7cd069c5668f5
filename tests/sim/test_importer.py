import numpy as np
import pytest
import trimesh

from sim.errors import MeshImportError
from sim.importer import load_plant
from sim.robot import RobotState, SimRobot


@pytest.fixture
def meshes(tmp_path):
    stem = trimesh.creation.cylinder(0.01, 0.4, sections=24)
    stem.apply_translation([0.1, 0.2, 0.2])  # not at the origin: the importer recentres
    leaf = trimesh.creation.box([0.08, 0.04, 0.002])
    leaf.apply_translation([0.15, 0.2, 0.3])
    stem.export(tmp_path / "stem.ply")
    leaf.export(tmp_path / "leaf.obj")
    scene = trimesh.Scene()
    scene.add_geometry(stem, geom_name="trunk")
    scene.add_geometry(leaf, geom_name="leaf_1")
    scene.export(tmp_path / "plant.glb")
    both = trimesh.util.concatenate([stem, leaf])
    labels = np.r_[np.ones(len(stem.faces), int), np.full(len(leaf.faces), 2)]
    v, f = both.vertices, both.faces
    hdr = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
           f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
           "property uchar label\nend_header\n")
    body = "".join(f"{a} {b} {c}\n" for a, b, c in v) + "".join(
        f"3 {a} {b} {c} {l}\n" for (a, b, c), l in zip(f, labels))
    (tmp_path / "labelled.ply").write_text(hdr + body)
    both.export(tmp_path / "unlabelled.ply")
    return tmp_path


def test_separate_meshes(meshes):
    p = load_plant(stem_mesh=meshes / "stem.ply", leaf_mesh=meshes / "leaf.obj")
    assert {part.label for part in p.parts} == {1, 2}
    lo, hi = p.bounds()
    assert abs(lo[2]) < 1e-9 and hi[2] == pytest.approx(0.4)
    seg = p.skeleton[0]
    assert np.allclose(2 * seg.radii, 0.02, atol=0.0015)
    assert np.allclose(seg.points[:, :2], 0, atol=0.002)
    robot = SimRobot(p, RobotState(0, 0.1, 0.0, None))
    for _ in range(90):
        robot.step(1 / 90, 1.0, 0.0, 0.0)
    assert robot.s > 0.1


@pytest.mark.parametrize("name", ["labelled.ply", "plant.glb"])
def test_one_labelled_mesh(meshes, name):
    p = load_plant(mesh=meshes / name)
    pts, lab = p.sample_surface(2000, 0)
    assert set(np.unique(lab)) == {1, 2}
    leaf_pts = pts[lab == 2]
    assert np.all(leaf_pts[:, 2] > 0.05)  # the box sits 10 cm above the stem base


def test_face_labels_argument(meshes):
    n = len(trimesh.load(meshes / "unlabelled.ply", process=False).faces)
    lab = np.ones(n, int)
    lab[-12:] = 2
    p = load_plant(mesh=meshes / "unlabelled.ply", face_labels=lab)
    assert sum(part.n_triangles for part in p.parts if part.label == 2) == 12


def test_errors_are_clear(meshes, tmp_path):
    with pytest.raises(MeshImportError, match="not found"):
        load_plant(stem_mesh=tmp_path / "missing.ply", leaf_mesh=meshes / "leaf.obj")
    (tmp_path / "bad.ply").write_text("ply\nthis is not a mesh\n")
    with pytest.raises(MeshImportError, match="cannot read"):
        load_plant(stem_mesh=tmp_path / "bad.ply", leaf_mesh=meshes / "leaf.obj")
    (tmp_path / "empty.obj").write_text("# no faces\nv 0 0 0\n")
    with pytest.raises(MeshImportError, match="empty"):
        load_plant(stem_mesh=tmp_path / "empty.obj", leaf_mesh=meshes / "leaf.obj")
    with pytest.raises(MeshImportError, match="unlabelled"):
        load_plant(mesh=meshes / "unlabelled.ply")
    with pytest.raises(MeshImportError, match="face labels for"):
        load_plant(mesh=meshes / "unlabelled.ply", face_labels=[1, 2])
    n = len(trimesh.load(meshes / "unlabelled.ply", process=False).faces)
    with pytest.raises(MeshImportError, match="0..3"):
        load_plant(mesh=meshes / "unlabelled.ply", face_labels=np.full(n, 7))
    with pytest.raises(MeshImportError, match="no stem"):
        load_plant(mesh=meshes / "unlabelled.ply", face_labels=np.full(n, 3))
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(MeshImportError, match="unsupported"):
        load_plant(stem_mesh=tmp_path / "x.txt")
    with pytest.raises(MeshImportError, match="give"):
        load_plant()
