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


def test_info_lists_presets_backgrounds_and_noise_profiles(capsys):
    assert run(["sim", "info", "--plant", "tomato", "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["name"] == "tomato"
    av = st["available"]
    assert {"tomato", "pepper", "cucumber", "olea"} <= set(av["presets"])
    assert {"lab", "wall40", "wall25", "curtain_striped", "none"} <= set(av["backgrounds"])
    assert {"d405", "d405_harsh"} <= set(av["noise_profiles"])
    assert run(["sim", "info", "--plant", "cucumber", "--set", "support=post"]) == 0
    out = capsys.readouterr().out
    assert "curtain_striped" in out and "d405_harsh" in out


def test_export_held_out_scene_with_in_range_ground_truth(tmp_path):
    from sim.splits import scenes

    spec = next(s for s in scenes("held_out") if s.background == "wall25")
    assert run(["sim", "export", "--scene", spec.name, "--frames", "2", "--out", str(tmp_path)]) == 0
    info = json.loads((tmp_path / "intrinsics.json").read_text())
    assert info["depth_range_m"] == [0.07, 0.5]
    head = (tmp_path / "gt_points.ply").read_bytes()[:400].decode("ascii", "replace")
    n = int(head.split("element vertex ")[1].split()[0])
    assert n > 200000  # the plant's 200k samples and the wall behind it
    assert "property uchar label" in head
    assert len(list((tmp_path / "labels").glob("*.png"))) == 2


def test_export_background_and_noise_flags(tmp_path):
    assert run(["sim", "export", "--plant", "pepper", "--set", "stem_colour=brown", "--background", "wall40",
                "--noise", "d405_rough", "--frames", "1", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "gt_points.ply").is_file()
