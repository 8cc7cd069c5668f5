"""The evaluation tool's surface accuracy: mesh -> samples -> one-way Chamfer to the ground truth.

``stembot slam eval --mesh M --surface-gt G`` aligns the mesh (built in the estimate's frame) with
the ATE's Umeyama alignment of the two trajectories, samples it and measures the distance of each
sample to the nearest ground-truth plant point (``services.semantics.mapper.evaluate.one_way_chamfer``).
Known answers: a plane 2 mm above a ground-truth plane is 2 mm away wherever it is, whatever rigid
frame the estimate is expressed in; a plant's own mesh is ~0 mm from its own surface samples. And
end to end: the PIN backend's mesh of a simulated climb, through the same files and command.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("skimage")

from cli.main import main as stembot  # noqa: E402
from services.slam.evaluation import EvaluationError, alignment, surface_errors  # noqa: E402
from common.se3 import inv, se3_exp  # noqa: E402
from services.slam.pin.surface import Mesh, SurfaceError, read_mesh, write_mesh  # noqa: E402
from services.slam.trajectory_io import write_tum  # noqa: E402

# An arbitrary rigid frame change between the estimate's world and the ground truth's.
A_TRUE = se3_exp(np.array([0.31, -0.12, 0.05, 0.4, -0.2, 1.1]))


def _trajectories(tmp_path):
    """Ground truth and the same path expressed in the estimate's frame (``A_TRUE^-1``)."""
    gt = [(int(i * 33_333_333), se3_exp(np.array([0.01 * i, 0.002 * i * i, 0.003 * i, 0.02 * i, 0.0, 0.01 * i])))
          for i in range(10)]
    est = [(s, inv(A_TRUE) @ T) for s, T in gt]
    write_tum(tmp_path / "gt.txt", gt)
    write_tum(tmp_path / "est.txt", est)
    return est, gt


def _plane(z: float, n: int = 41, size: float = 0.1) -> Mesh:
    u = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(u, u, indexing="ij")
    V = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return Mesh(V, np.concatenate([np.column_stack([a, b, c]), np.column_stack([b, d, c])]))


def _write_gt_ply(path, pts, labels):
    from sim.export import write_ply_points

    write_ply_points(path, pts, labels)


def test_alignment_recovers_the_frame_change(tmp_path):
    est, gt = _trajectories(tmp_path)
    np.testing.assert_allclose(alignment(est, gt), A_TRUE, atol=1e-7)
    with pytest.raises(EvaluationError):
        alignment(est[:2], gt)


def test_eval_reports_a_known_chamfer_distance_through_the_cli(tmp_path, capsys):
    est, gt = _trajectories(tmp_path)
    # Ground truth: a dense labelled plane z = 0 (label 1), plus "pot" points (label 3) that the
    # plant-only measure must ignore although they lie right on the mesh.
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(-0.08, 0.08, (200_000, 2)), np.zeros(200_000)])
    pot = np.column_stack([rng.uniform(-0.05, 0.05, (20_000, 2)), np.full(20_000, 0.002)])
    _write_gt_ply(tmp_path / "gt.ply", np.vstack([plane, pot]),
                  np.concatenate([np.ones(200_000, np.uint8), np.full(20_000, 3, np.uint8)]))
    # The mesh, 2 mm above the plane in the ground truth's frame, stored in the estimate's frame.
    m = _plane(0.002)
    Ainv = inv(A_TRUE)
    write_mesh(str(tmp_path / "mesh.ply"), Mesh(m.vertices @ Ainv[:3, :3].T + Ainv[:3, 3], m.triangles))
    rc = stembot(["slam", "eval", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                  "--mesh", str(tmp_path / "mesh.ply"), "--surface-gt", str(tmp_path / "gt.ply"),
                  "--mesh-samples", "4000", "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    s = json.loads(out)["surface"]
    assert s["samples"] == 4000
    # sqrt(2^2 + in-plane nearest-neighbour gap^2): the GT spacing is ~0.36 mm, so < 2.1 mm.
    assert 0.00199 < s["mean_m"] < 0.0021 and 0.00199 < s["median_m"] < 0.0021, s
    assert s["std_m"] < 0.0002
    # Text output names the measure.
    rc = stembot(["slam", "eval", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                  "--mesh", str(tmp_path / "mesh.ply"), "--surface-gt", str(tmp_path / "gt.ply")])
    assert rc == 0 and "one-way Chamfer" in capsys.readouterr().out


def test_a_plants_own_mesh_is_on_its_ground_truth(tmp_path, capsys):
    from sim.plants import make_plant

    est, gt = _trajectories(tmp_path)
    plant = make_plant("dracaena", 0)
    stem = plant.parts_with_label(1)[0]
    Ainv = inv(A_TRUE)
    write_mesh(str(tmp_path / "stem.ply"), Mesh(stem.vertices @ Ainv[:3, :3].T + Ainv[:3, 3], stem.triangles))
    rc = stembot(["slam", "eval", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                  "--mesh", str(tmp_path / "stem.ply"), "--surface-gt", "dracaena", "--mesh-samples", "3000",
                  "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    s = json.loads(out)["surface"]
    assert s["mean_m"] < 0.0005 and s["median_m"] < 0.0005, s
    assert 0 < s["coverage"] < 1  # the stem alone is part of the plant


def test_bad_surface_inputs_are_clear_errors(tmp_path, capsys):
    _trajectories(tmp_path)
    write_mesh(str(tmp_path / "mesh.ply"), _plane(0.0))
    base = ["slam", "eval", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt")]
    assert stembot(base + ["--mesh", str(tmp_path / "mesh.ply")]) == 2  # needs --surface-gt
    assert stembot(base + ["--mesh", str(tmp_path / "none.ply"), "--surface-gt", "dracaena"]) == 1
    assert stembot(base + ["--mesh", str(tmp_path / "mesh.ply"), "--surface-gt", "no_such_plant"]) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err and "neither a PLY file nor a plant" in err
    with pytest.raises(SurfaceError):
        read_mesh(str(tmp_path / "none.ply"))
    with pytest.raises(EvaluationError):
        surface_errors(np.zeros((0, 3)), np.zeros((10, 3)))


def test_pin_mesh_of_a_climb_is_evaluated_end_to_end(climb, climb_run, tmp_path, capsys):
    """The backend's whole-map mesh after the 24-frame climb (the session fixture ``climb_run``),
    written as ``slam run --mesh-out`` does, then evaluated against the plant's labelled surface.
    The whole map includes the far leaves (35-50 cm, 3-5 mm of depth noise): measured 4.35 mm
    mean, 3.76 mm median, 29 % of the plant within 5 mm. Bounds with margin: mean < 6 mm,
    median < 5 mm (the stem region alone is held to a 2 mm median in
    ``test_pin_loop_and_surface``)."""
    from services.slam.cli import _write_mesh

    backend, _ = climb_run
    _write_mesh(backend, str(tmp_path / "mesh.ply"))
    write_tum(tmp_path / "est.txt", [(s, T) for _, s, T in backend.trajectory()])
    write_tum(tmp_path / "gt.txt", climb.truth)
    capsys.readouterr()
    rc = stembot(["slam", "eval", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                  "--mesh", str(tmp_path / "mesh.ply"), "--surface-gt", "dracaena", "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    s = json.loads(out)["surface"]
    assert s["mean_m"] < 0.006 and s["median_m"] < 0.005, s
    assert 0.1 < s["coverage"] < 1


def test_mesh_out_needs_the_pin_backend(tmp_path, capsys):
    import cv2

    seq = tmp_path / "seq"
    (seq / "depth").mkdir(parents=True)
    cv2.imwrite(str(seq / "depth/0.png"), np.full((48, 64), 1000, np.uint16))
    (seq / "depth.txt").write_text("1.0 depth/0.png\n")
    rc = stembot(["slam", "run", "--source", f"tum:{seq}", "--backend", "fast", "--out", str(tmp_path / "est.txt"),
                  "--mesh-out", str(tmp_path / "mesh.ply"), "--quiet"])
    assert rc == 1 and "needs a backend with an implicit map" in capsys.readouterr().err
    assert not (tmp_path / "mesh.ply").exists() and not (tmp_path / "est.txt").exists()
