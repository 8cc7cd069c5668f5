"""Camera sources behind one interface, and the frame pump that publishes them at a rate."""

from __future__ import annotations

import importlib.util
import json
import threading

import cv2
import numpy as np
import pytest

from common.messages import Frame, Intrinsics
from common.recording import McapRecorder
from services.bridge.camera import CameraError, CameraUnavailable, make_camera
from services.bridge.camera.mcap_source import McapFrames
from services.bridge.camera.realsense import RealSenseCamera
from services.bridge.camera.tum import TumFolder, associate
from services.bridge.config import CameraSourceConfig
from services.bridge.camera_pump import FramePump


def _tum_folder(root, n=5, with_intrinsics=False, w=64, h=48):
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for i in range(n):
        t = 1305031102.0 + i / 30.0
        depth = np.full((h, w), 5000 + 100 * i, np.uint16)  # 1.0 m + 2 cm per frame at 5000/m
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[..., 0] = 10 * i  # red channel, to check the BGR->RGB flip
        cv2.imwrite(str(root / f"depth/{t:.6f}.png"), depth)
        cv2.imwrite(str(root / f"rgb/{t + 0.004:.6f}.png"), rgb[:, :, ::-1])
        rgb_lines.append(f"{t + 0.004:.6f} rgb/{t + 0.004:.6f}.png")
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if with_intrinsics:
        (root / "intrinsics.json").write_text(json.dumps({"fx": 50.0, "fy": 51.0, "cx": 31.5, "cy": 23.5,
                                                          "depth_scale": 1000.0}))
    return root


def test_tum_folder_replays_with_default_scale_and_intrinsics(tmp_path):
    src = TumFolder(_tum_folder(tmp_path), loop=False)
    with src:
        frames = []
        while (f := src.read()) is not None:
            frames.append(f)
    assert len(frames) == 5
    f = frames[2]
    assert f.depth_scale == 5000.0 and f.depth.dtype == np.uint16
    assert f.depth[0, 0] / f.depth_scale == pytest.approx(1.04)
    assert f.rgb is not None and f.rgb[0, 0, 0] == 20 and f.rgb[0, 0, 2] == 0
    assert f.intrinsics.fx == pytest.approx(525 * 64 / 640) and f.intrinsics.width == 64
    assert f.stamp_ns == int(f"{1305031102.0 + 2 / 30.0:.6f}".replace(".", "")) * 1000  # exact, no float error
    assert [x.stamp_ns for x in frames] == sorted(x.stamp_ns for x in frames)


def test_tum_folder_reads_intrinsics_json_and_loops(tmp_path):
    src = TumFolder(_tum_folder(tmp_path, n=2, with_intrinsics=True), loop=True)
    with src:
        got = [src.read() for _ in range(5)]
    assert all(g is not None for g in got)
    assert got[0].intrinsics.fy == 51.0 and got[0].depth_scale == 1000.0
    assert got[2].stamp_ns == got[0].stamp_ns  # looped


def test_tum_errors_are_typed(tmp_path):
    with pytest.raises(CameraError):
        TumFolder(tmp_path / "missing").open()
    (tmp_path / "depth.txt").write_text("not-a-number x.png\n")
    with pytest.raises(CameraError, match="expected 'timestamp path'"):
        TumFolder(tmp_path).open()


def test_associate_pairs_nearest_within_tolerance():
    depth = [(1.00, "d1"), (2.00, "d2"), (3.00, "d3")]
    rgb = [(0.99, "r1"), (1.02, "r1b"), (2.5, "r2"), (3.015, "r3")]
    assert associate(depth, rgb, 0.02) == [(1.00, "d1", "r1"), (2.00, "d2", None), (3.00, "d3", "r3")]


def _frame(seq, w=32, h=24):
    return Frame(seq=seq, stamp_ns=1000 + seq, intrinsics=Intrinsics(fx=30, fy=30, cx=15.5, cy=11.5, width=w, height=h),
                 depth_scale=10000.0, depth=np.full((h, w), 100 + seq, np.uint16),
                 rgb=np.full((h, w, 3), seq, np.uint8))


def test_mcap_source_replays_recorded_frames(tmp_path):
    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as rec:
        for i in range(4):
            rec.add("stembot/r1/camera/rgbd", _frame(i).encode(), log_time_ns=10 + i)
        rec.add("stembot/r1/robot/tof", b"\x80", log_time_ns=20)  # other keys are ignored
        rec.add("stembot/r1/camera/rgbd", b"not msgpack", log_time_ns=30)  # counted, skipped
    src = McapFrames(path, loop=False)
    with src:
        got = []
        while (f := src.read()) is not None:
            got.append(f)
    assert [int(g.depth[0, 0]) for g in got] == [100, 101, 102, 103]
    assert got[1].stamp_ns == 1001 and got[1].depth_scale == 10000.0
    assert src.bad == 1


def test_realsense_without_pyrealsense2_says_what_to_install():
    if importlib.util.find_spec("pyrealsense2") is not None:
        pytest.skip("pyrealsense2 is installed here")
    with pytest.raises(CameraUnavailable, match="pip install"):
        RealSenseCamera().open()


def test_make_camera_registry(tmp_path):
    assert make_camera(CameraSourceConfig(source="none")) is None
    assert isinstance(make_camera(CameraSourceConfig(source="tum", path=str(tmp_path))), TumFolder)
    with pytest.raises(CameraError, match="mode=sim"):
        make_camera(CameraSourceConfig(source="sim"))


def test_frame_pump_paces_and_encodes(tmp_path):
    src = TumFolder(_tum_folder(tmp_path, n=3), loop=True)
    out = []
    pump = FramePump(src, rate_hz=200.0, on_frame=out.append, rgb_codec="jpeg", depth_codec="png")
    pump.run(threading.Event(), max_frames=7)
    assert [f.seq for f in out] == list(range(7))
    back = Frame.decode(out[4].encode())  # through the message layer's image codecs
    assert back.depth_codec == "png" and np.array_equal(back.depth, out[4].depth)
    assert back.rgb_codec == "jpeg" and np.abs(back.rgb.astype(int) - out[4].rgb.astype(int)).max() < 8
    src.close()


def test_frame_pump_retries_a_failing_source(tmp_path):
    src = TumFolder(tmp_path / "nowhere")
    stop = threading.Event()
    pump = FramePump(src, 10.0, on_frame=lambda f: None, retry_s=0.01)
    t = threading.Thread(target=pump.run, args=(stop,))
    t.start()
    threading.Event().wait(0.1)
    stop.set()
    t.join(2)
    assert not t.is_alive() and pump.stats.errors >= 2 and "does not exist" in pump.stats.last_error
