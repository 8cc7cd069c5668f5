import argparse
import json

import cv2

from sim.cli import add_arguments


def run(argv):
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command", required=True)
    add_arguments(sub)
    args = ap.parse_args(argv)
    return args.func(args)


def test_info_json(capsys):
    assert run(["sim", "info", "--plant", "olea", "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["name"] == "olea" and st["leaf_count"] > 0 and st["junction_angles_deg"]


def test_render_writes_images_and_plots(tmp_path):
    assert run(["sim", "render", "--plant", "bench_junction90", "--out", str(tmp_path), "--images", "2",
                "--stride", "2"]) == 0
    for name in ("rgb_0000.png", "depth_0000.png", "labels_0002.png", "overview.png", "plan.png",
                 "cloud.ply", "skeleton.ply"):
        assert (tmp_path / name).is_file(), name
    assert cv2.imread(str(tmp_path / "depth_0000.png"), cv2.IMREAD_UNCHANGED).dtype.name == "uint16"


def test_export_tum_folder(tmp_path):
    assert run(["sim", "export", "--plant", "bench_16mm", "--frames", "3", "--out", str(tmp_path)]) == 0
    assert len((tmp_path / "groundtruth.txt").read_text().splitlines()) == 2 + 3
    assert len(list((tmp_path / "depth").glob("*.png"))) == 3
