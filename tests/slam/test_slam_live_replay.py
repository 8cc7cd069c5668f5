"""``services.slam.live_replay`` and ``stembot slam replay``: a live mission's recording (frames,
robot/state, sim/truth, slam/pose) processed again offline, to tell the data from the live node.

The recording is written here the way ``stembot record`` writes one: a short simulated climb,
the climb controller's commands as ``robot/state``, the truth per frame, and "live" poses from a
backend that got every second frame (as a node on a busy machine does).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.messages import Frame, Pose, RobotState
from common.recording import McapRecorder
from services.slam.backend import SlamError
from services.slam.config import SlamConfig
from services.slam.fast_backend import FastBackend
from services.slam.live_replay import compare, heading_error_deg, load_live_recording, replay_live
from services.slam.odometry import CommandMotion, CommandOdometry

sequence = pytest.importorskip("sim.sequence")

REPO = Path(__file__).resolve().parents[2]
KEY = "stembot/stembot/"


class Commands(sequence.ClimbController):
    """The climb controller, keeping each (time, vertical, yaw, pitch) it commands."""

    def __init__(self, *a, t0_ns: int, **k) -> None:
        super().__init__(*a, **k)
        self.t0_ns, self.log = t0_ns, []

    def command(self, robot, dt):
        v, y, p = super().command(robot, dt)
        self.log.append((self.t0_ns + int(round(robot.time * 1e9)), v, y, p))
        return v, y, p


def _rotate_about_z(T: np.ndarray, deg: float, centre: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    R = np.eye(4)
    R[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    C = np.eye(4)
    C[:3, 3] = centre
    return C @ R @ np.linalg.inv(C) @ T


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, dict[int, np.ndarray]]:
    """(the MCAP, the live poses it holds by seq): 24 frames of an olea climb at 15 frames/s,
    the live node processing every second one with the commands."""
    t0 = sequence.T0_NS
    ctl = Commands(setpoint_m=0.020, t0_ns=t0)
    frames = list(sequence.climb_sequence("olea", n_frames=24, fps=15.0, controller=ctl, t0_ns=t0))
    path = tmp_path_factory.mktemp("rec") / "live.mcap"
    rec = McapRecorder(path)
    odo = CommandOdometry()
    for stamp, v, y, p in ctl.log[::6]:  # the bridge's robot/state is far sparser than the control loop
        odo.add(stamp, v, y, 0.0, p)
        rec.add(KEY + "robot/state", RobotState(stamp_ns=stamp, connected=True, vertical=v, yaw=y, pitch=p).encode(),
                stamp)
    backend = FastBackend(SlamConfig())
    backend.reanchor(frames[0].T_world_camera)
    live: dict[int, np.ndarray] = {}
    for f in frames:
        msg = Frame(seq=f.seq, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics, depth_scale=f.depth_scale,
                    depth=f.depth, T_body_camera=f.T_body_camera)
        rec.add(KEY + "camera/rgbd", msg.encode(), f.stamp_ns)
        rec.add(KEY + "sim/truth", Pose(seq=f.seq, stamp_ns=f.stamp_ns, T_world_camera=f.T_world_camera).encode(),
                f.stamp_ns)
        if f.seq % 2 == 0:
            est = backend.process(msg, odometry=CommandMotion(odo, f.T_body_camera))
            live[est.seq] = est.T_world_camera
            rec.add(KEY + "slam/pose", Pose(seq=est.seq, stamp_ns=est.stamp_ns, T_world_camera=est.T_world_camera,
                                            state=est.state.value).encode(), f.stamp_ns + 50_000_000)
    rec.close()
    return path, live


def test_the_live_frames_replayed_offline_give_the_live_poses_again(recording):
    path, live = recording
    rec = load_live_recording(path)
    assert len(rec.frames) == 24 and rec.processed_seqs() == sorted(live)
    assert len(rec.truth) == 24 and len(rec.states) > 10
    again = replay_live(rec, SlamConfig(), frames="live", odometry=True, anchor="truth")
    assert [e.seq for e in again] == sorted(live)
    for e in again:  # same frames, same commands, same anchor: the same poses
        np.testing.assert_allclose(e.T_world_camera, live[e.seq], atol=1e-9)
    every = replay_live(rec, SlamConfig(), frames="all", odometry=True, anchor="truth")
    assert len(every) == 24 and all(e.state.value == "ok" for e in every)


def test_compare_shows_a_live_heading_error_the_offline_runs_do_not_have(recording, tmp_path):
    path, live = recording
    rec = load_live_recording(path)
    first = min(live)
    centre = rec.truth[first][:3, 3]
    # a live node that got a turn 3 degrees wrong at the start: the whole trajectory is turned
    rec.live = [Pose(seq=p.seq, stamp_ns=p.stamp_ns, state=p.state,
                     T_world_camera=_rotate_about_z(np.asarray(p.T_world_camera), 3.0, centre)) for p in rec.live]
    rows = {r.run: r for r in compare(rec, SlamConfig())}
    lv = rows["live (as published)"]
    off = rows["offline, live frames, commands"]
    assert lv.heading_max_deg == pytest.approx(3.0, abs=0.7)
    assert off.heading_max_deg < 1.0
    assert lv.raw_ate_mm > off.raw_ate_mm
    assert rows["offline, every recorded frame, commands"].poses == 24


def test_a_live_node_anchored_at_a_tilted_start_is_reproduced_by_the_initial_pose_row(recording):
    """The live-against-offline gap of missions with an unmeasured start pose: the nominal
    start pose, while the pitch loop had tilted the body before the first frame, turned the
    whole live trajectory about the start. Replayed at the same anchor it is the live one."""
    from dataclasses import replace

    path, _ = recording
    rec = load_live_recording(path)
    first = min(int(p.seq) for p in rec.live)
    c, s = np.cos(np.radians(5.0)), np.sin(np.radians(5.0))
    tilt = np.eye(4)
    tilt[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # 5 deg of pitch
    T0 = rec.truth[first] @ tilt
    cfg = replace(SlamConfig(), initial_pose=tuple(T0.ravel()))
    live = replay_live(rec, cfg, frames="live", odometry=True, anchor="initial_pose")
    rec.live = [Pose(seq=e.seq, stamp_ns=e.stamp_ns, T_world_camera=e.T_world_camera, state=e.state.value)
                for e in live]
    rows = {r.run: r for r in compare(rec, cfg)}
    at_start = rows["offline, live frames, commands, at initial_pose"]
    assert at_start.raw_ate_mm == pytest.approx(rows["live (as published)"].raw_ate_mm, rel=1e-6)
    assert rows["live (as published)"].raw_ate_mm > 2 * rows["offline, live frames, commands"].raw_ate_mm
    # the shape is the same: only the frame is turned
    assert rows["live (as published)"].aligned_ate_mm < 2 * rows["offline, live frames, commands"].aligned_ate_mm + 0.2


def test_heading_error_is_the_rotation_about_world_z():
    T = np.eye(4)
    truth = {0: T, 1: T}
    turned = {0: T, 1: _rotate_about_z(T, -5.0, np.zeros(3))}
    hmax, hlast = heading_error_deg(turned, truth)
    assert hmax == pytest.approx(5.0, abs=1e-6) and hlast == pytest.approx(5.0, abs=1e-6)
    tilted = np.eye(4)
    tilted[:3, :3] = [[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]]
    assert heading_error_deg({0: tilted}, {0: T})[0] < 1e-6  # a tilt about x is not a heading


def test_a_recording_without_slam_poses_is_refused(tmp_path):
    path = tmp_path / "frames_only.mcap"
    rec = McapRecorder(path)
    f = next(sequence.climb_sequence("olea", n_frames=1))
    rec.add(KEY + "camera/rgbd", Frame(seq=0, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics,
                                       depth_scale=f.depth_scale, depth=f.depth).encode())
    rec.close()
    with pytest.raises(SlamError, match="slam/pose"):
        load_live_recording(path)


def test_stembot_slam_replay_prints_the_comparison(recording):
    path, _ = recording
    r = subprocess.run([sys.executable, "-m", "cli.main", "slam", "replay", str(path)], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "live (as published)" in r.stdout and "offline, live frames, commands" in r.stdout
    assert "24 frames recorded, 12 live poses" in r.stdout


def test_stembot_slam_replay_refuses_a_missing_recording_in_one_line(tmp_path):
    missing = tmp_path / "absent.mcap"
    r = subprocess.run([sys.executable, "-m", "cli.main", "slam", "replay", str(missing)], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"recording '{missing}' does not exist" in r.stderr + r.stdout
