"""The SLAM preset comes from the data (issue 20.5): a declared depth range, else a depth sample."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from common.errors import ConfigError
from services.slam.presets import choose_preset, depth_sample
from services.slam.sources import open_source
from slam_fixtures import pyramid_depth

REPO = Path(__file__).resolve().parents[2]


def test_a_d405_range_picks_d405_and_a_room_range_picks_room():
    c = choose_preset((0.07, 0.5))
    assert c.name == "d405" and c.basis == "depth_range"
    assert "0.07-0.5 m" in c.why and "intrinsics.json" in c.why
    assert dict(c.shares)["d405"] == pytest.approx(1.0)
    assert choose_preset((0.3, 4.0)).name == "room"
    assert choose_preset((0.5, 6.0)).name == "room"   # a RealSense D435 indoors
    assert choose_preset((0.1, 0.4)).name == "d405"   # inside both: the finer preset


def test_without_a_range_the_depth_sample_decides():
    rng = np.random.default_rng(0)
    plant = rng.uniform(0.08, 0.45, 5000)           # a stem and leaves at 8-45 cm
    room = rng.uniform(0.8, 3.5, 5000)              # walls and furniture
    c = choose_preset(None, plant)
    assert c.name == "d405" and c.basis == "depth_sample" and "first frames" in c.why
    assert choose_preset(None, room).name == "room"
    # a D405 view with a wall 0.4 m behind the plant is still the D405's
    assert choose_preset(None, np.concatenate([plant, np.full(3000, 0.4)])).name == "d405"
    # zeros are "no measurement", not depth
    assert choose_preset(None, np.concatenate([room, np.zeros(20000)])).name == "room"


def test_no_evidence_is_the_robots_camera_and_explicit_wins():
    c = choose_preset(None, np.zeros(100))
    assert c.name == "d405" and c.basis == "default"
    c = choose_preset((0.07, 0.5), None, explicit="room")
    assert c.name == "room" and c.basis == "explicit"


def test_bad_input_is_one_clear_error():
    with pytest.raises(ConfigError, match="min < max"):
        choose_preset((0.5, 0.07))
    with pytest.raises(ConfigError, match="two numbers"):
        choose_preset(("a", None))
    with pytest.raises(ConfigError, match="unknown SLAM preset"):
        choose_preset(None, None, explicit="moon")


def _folder(root: Path, z_m: float, depth_range=None, n: int = 4, labels: bool = False) -> Path:
    """A TUM folder of a pyramid at ``z_m`` with intrinsics.json (and its depth range, if given)."""
    (root / "depth").mkdir(parents=True)
    lines = []
    for i in range(n):
        d = pyramid_depth(scale=5000.0 * z_m / 0.2, shift_px=0.5 * i)  # the fixture's pyramid is ~0.2 m
        cv2.imwrite(str(root / f"depth/{i}.png"), d)
        if labels:
            (root / "labels").mkdir(exist_ok=True)
            cv2.imwrite(str(root / f"labels/{i}.png"), np.full(d.shape, 2, np.uint8))
        lines.append(f"{10 + i / 30:.6f} depth/{i}.png")
    (root / "depth.txt").write_text("\n".join(lines) + "\n")
    info = {"fx": 200.0, "fy": 200.0, "cx": 63.5, "cy": 47.5, "width": 128, "height": 96, "depth_scale": 5000.0}
    if depth_range is not None:
        info["depth_range_m"] = list(depth_range)
    (root / "intrinsics.json").write_text(json.dumps(info))
    return root


def test_a_tum_folder_takes_its_declared_range_else_its_depths(tmp_path):
    src = open_source(f"tum:{_folder(tmp_path / 'a', 2.0, (0.07, 0.5))}")
    assert src.depth_range_m == (0.07, 0.5)
    assert src.choose_preset().name == "d405"       # the declared range beats the measured 2 m
    src = open_source(f"tum:{_folder(tmp_path / 'b', 0.2)}")
    assert src.depth_range_m is None
    assert src.choose_preset().basis == "depth_sample" and src.preset == "d405"
    src = open_source(f"tum:{_folder(tmp_path / 'c', 2.0)}")
    assert src.preset == "room"
    z = depth_sample(src.frames())
    assert z.size and 2.0 <= float(np.median(z)) <= 3.5  # the pyramid spans 1-1.75x its apex depth


def test_a_bad_declared_range_is_one_error(tmp_path):
    from services.slam.sources import SourceError

    with pytest.raises(SourceError, match="depth_range_m"):
        open_source(f"tum:{_folder(tmp_path / 'a', 0.2, (0.5, 0.1))}")


def _stembot(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_slam_run_prints_the_preset_it_took_and_why(tmp_path):
    seq = _folder(tmp_path / "seq", 0.2, (0.07, 0.5), n=3)
    r = _stembot("slam", "run", "--source", f"tum:{seq}", "--out", str(tmp_path / "est.txt"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "SLAM preset d405: the data's declared depth range 0.07-0.5 m" in r.stdout
    assert "preset d405)" in r.stdout
    r = _stembot("slam", "run", "--source", f"tum:{seq}", "--preset", "room", "--out",
                 str(tmp_path / "est.txt"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "SLAM preset room: asked for" in r.stdout


def test_map_build_slam_uses_the_same_rule(tmp_path):
    seq = _folder(tmp_path / "seq", 0.2, (0.07, 0.5), n=3, labels=True)
    r = _stembot("map", "build", "--source", f"tum:{seq}", "--slam", "fast", "--out", str(tmp_path / "m.msgpack"))
    assert "SLAM preset d405: the data's declared depth range 0.07-0.5 m" in r.stdout, r.stdout + r.stderr
    assert r.returncode == 0, r.stderr


def test_a_split_scene_is_a_source_and_a_bad_name_one_error():
    pytest.importorskip("sim.splits")
    from services.slam.sources import SourceError

    with pytest.raises(SourceError, match="unknown scene"):
        open_source("scene:no-such-scene")
    src = open_source("scene:tomato-s5-wall40-d405_rough", frames=3)
    assert src.info["split"] == "tuning" and len(list(src.frames())) == 3
    assert src.preset == "d405"  # from its depths: a D405 view with a wall inside the range
