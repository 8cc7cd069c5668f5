import numpy as np
import pytest

from common.keys import Keys
from common.messages import Frame, Intrinsics, Pose
from common.recording import McapRecorder
from services.slam.fast_backend import FastBackend
from services.slam.replay import run_backend
from services.slam.sources import SourceError, open_source

from slam_fixtures import pyramid_depth


def test_mcap_source_reads_frames_and_truth(tmp_path):
    keys = Keys()
    K = Intrinsics(fx=200.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        for i in range(5):
            stamp = 1_000_000_000 + i * 33_000_000
            rec.add(keys.topic("camera/rgbd"), Frame(seq=i, stamp_ns=stamp, intrinsics=K, depth_scale=10000.0,
                                                     depth=pyramid_depth()).encode(), stamp)
            rec.add(keys.topic("sim/truth"), Pose(seq=i, stamp_ns=stamp, T_world_camera=np.eye(4)).encode(), stamp)
        rec.add(keys.topic("camera/rgbd"), b"\x00garbage", 2_000_000_000)  # skipped, not fatal
    src = open_source(f"mcap:{path}")
    frames = list(src.frames())
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    assert src.ground_truth is not None and len(src.ground_truth) == 5
    result = run_backend(FastBackend(), frames)
    assert result.states() == {"ok": 5}


def test_bad_specs():
    for spec in ("nothing", "tum:", "ftp:x", "sim:dracaena:notanumber"):
        with pytest.raises(SourceError):
            open_source(spec)
    with pytest.raises(SourceError):
        open_source("mcap:/no/such/file.mcap")
