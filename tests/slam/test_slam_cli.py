"""``stembot slam run`` and ``stembot slam eval`` as subprocesses."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from services.slam.trajectory_io import read_tum, write_tum
from slam_fixtures import pyramid_depth

REPO = Path(__file__).resolve().parents[2]


def _stembot(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", "slam", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_run_on_a_tum_folder_then_eval(tmp_path):
    seq = tmp_path / "seq"
    (seq / "depth").mkdir(parents=True)
    lines, gt = [], []
    for i in range(6):
        # TUM depth is 1/5000 m; the pyramid slides 0.5 px per frame (about 0.5 mm at 20 cm).
        d = pyramid_depth(scale=5000.0, shift_px=0.5 * i)
        cv2.imwrite(str(seq / f"depth/{i}.png"), d)
        lines.append(f"{10 + i / 30:.6f} depth/{i}.png")
        T = np.eye(4)
        gt.append((int(round((10 + i / 30) * 1e9)), T))
    (seq / "depth.txt").write_text("\n".join(lines) + "\n")
    write_tum(seq / "groundtruth.txt", gt)
    est = tmp_path / "est.txt"
    r = _stembot("run", "--source", f"tum:{seq}", "--preset", "d405", "--intrinsics", "200,200,63.5,47.5",
                 "--out", str(est), "--gt-out", str(tmp_path / "gt.txt"))
    assert r.returncode == 0, r.stderr
    assert "6 frames" in r.stdout and "ATE RMSE" in r.stdout
    poses = read_tum(est)
    assert len(poses) == 6
    # The pyramid moves sideways in the image: the camera must have moved, by millimetres.
    assert 1e-4 < np.linalg.norm(poses[-1][1][:3, 3]) < 0.01
    r = _stembot("eval", "--est", str(est), "--gt", str(tmp_path / "gt.txt"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["matched"] == 6 and out["ate_rmse_m"] < 0.01


def test_errors_are_one_line_and_nonzero(tmp_path):
    r = _stembot("run", "--source", f"tum:{tmp_path / 'missing'}", "--out", str(tmp_path / "o.txt"))
    assert r.returncode != 0 and "error:" in r.stderr and "Traceback" not in r.stderr
    r = _stembot("run", "--source", "bogus", "--out", str(tmp_path / "o.txt"))
    assert r.returncode != 0 and "error:" in r.stderr
    (tmp_path / "a.txt").write_text("not a trajectory\n")
    r = _stembot("eval", "--est", str(tmp_path / "a.txt"), "--gt", str(tmp_path / "a.txt"))
    assert r.returncode != 0 and "error:" in r.stderr and "Traceback" not in r.stderr
