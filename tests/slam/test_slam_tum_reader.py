import cv2
import numpy as np

from common.se3 import se3_exp
from services.slam.trajectory_io import write_tum
from services.slam.tum_reader import open_sequence


def test_tum_layout_with_association(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb_lines, depth_lines = ["# rgb"], ["# depth"]
    for i in range(4):
        t_rgb, t_d = 100.0 + i / 30, 100.0 + i / 30 + 0.004
        cv2.imwrite(str(tmp_path / f"rgb/{i}.png"), np.full((48, 64, 3), i * 40, np.uint8))
        cv2.imwrite(str(tmp_path / f"depth/{i}.png"), np.full((48, 64), 5000 + i, np.uint16))
        rgb_lines.append(f"{t_rgb:.6f} rgb/{i}.png")
        depth_lines.append(f"{t_d:.6f} depth/{i}.png")
    (tmp_path / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (tmp_path / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    write_tum(tmp_path / "groundtruth.txt", [(int(100e9 + i * 1e7), se3_exp(np.r_[i * 0.01, 0, 0, 0, 0, 0]))
                                             for i in range(20)])
    seq = open_sequence(tmp_path, intrinsics=(50.0, 50.0, 31.5, 23.5))
    assert len(seq) == 4 and seq.depth_scale == 5000.0
    frames = list(seq.frames(with_rgb=True))
    assert [f.seq for f in frames] == [0, 1, 2, 3]
    assert frames[2].depth[0, 0] == 5002 and frames[2].rgb[0, 0, 0] == 80
    assert frames[1].stamp_ns == int(round(float(f"{100.0 + 1 / 30 + 0.004:.6f}") * 1e9))
    assert frames[0].intrinsics.width == 64 and frames[0].intrinsics.fx == 50.0
    assert len(seq.ground_truth) == 20
