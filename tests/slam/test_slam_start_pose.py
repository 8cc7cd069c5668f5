"""The first frame's pose from the robot's own ToF: the nominal start pitched to the measured pitch."""

import time

import numpy as np
import pytest

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Frame, Intrinsics, Pose, TofReading
from common.runtime import Service
from services.slam.config import SlamConfig
from common.se3 import pose_distance
from services.slam.node import SlamNode
from services.slam.start_pose import StartConfig, StartPose, pitched_start
from sim.plants import make_plant
from sim.robot import RobotState as SimStart, SimRobot

from slam_fixtures import pyramid_depth

NOMINAL = 0.22  # the simulated robot's initial pitch: what the mission's start pose is computed at


def _readings(robot: SimRobot, n: int, t0: float = 0.0) -> list[tuple[int, float]]:
    """``n`` noisy readings of the simulated VL6180X at the robot's pose, 90 Hz."""
    o, d = robot.tof_ray()
    out = []
    for i in range(n):
        t = t0 + i / 90.0
        robot.tof.update(t, robot.scene, o, d)
        out.append((int(t * 1e9), robot.tof.value))
    return out


@pytest.mark.parametrize("true_pitch", [0.19, 0.25, 0.27])
def test_the_measured_start_is_the_true_camera_pose_where_the_nominal_one_is_degrees_off(true_pitch):
    plant = make_plant("dracaena", seed=0)
    nominal = SimRobot(plant, start=SimStart(0, 0.05, 0.0))
    real = SimRobot(plant, start=SimStart(0, 0.05, 0.0, pitch=true_pitch), seed=7)
    T0, T_true = nominal.camera_pose(), real.camera_pose()
    start = StartPose(StartConfig(nominal_pitch_rad=NOMINAL))
    readings = _readings(real, 90)  # half a second either side of the frame
    for t, d in readings:
        start.add(t, d)
    est = start.first_pose(T0, real.config.T_body_camera, readings[45][0])
    _, off_nominal = pose_distance(T0, T_true)
    moved, off = pose_distance(est.T_world_camera, T_true)
    assert off_nominal > np.radians(1.5)  # what a start at the nominal pose costs
    assert off < np.radians(0.4) and moved < 0.0005, (np.degrees(off), moved)
    assert est.pitch_rad == pytest.approx(true_pitch, abs=0.007)


def test_a_stake_in_the_beam_and_a_missing_tof_leave_the_nominal_start():
    T0 = np.eye(4)
    # a few readings of a stake 10 mm nearer among the stem's are dropped as outliers
    start = StartPose(StartConfig(nominal_pitch_rad=NOMINAL, min_readings=20))
    stem = 0.012 + 0.035 * np.tan(0.25)
    for i in range(60):
        start.add(i * 11_000_000, stem - (0.010 if i % 10 == 0 else 0.0))
    pitch, n = start.measured_pitch(30 * 11_000_000)
    assert pitch == pytest.approx(0.25, abs=1e-6) and n == 54
    # a beam held by something else altogether: far off the nominal pitch, no correction
    held = StartPose(StartConfig(nominal_pitch_rad=NOMINAL))
    for i in range(60):
        held.add(i * 11_000_000, 0.004)
    est = held.first_pose(T0, np.eye(4), 60 * 11_000_000)
    assert np.array_equal(est.T_world_camera, T0) and "nominal start" in est.note
    # no readings at all (no ToF, or not valid): the nominal start after a short wait
    none = StartPose(StartConfig(nominal_pitch_rad=NOMINAL, wait_s=0.05))
    none.add(0, 0.02, valid=False)
    none.wait(1_000_000_000)
    est = none.first_pose(T0, np.eye(4), 1_000_000_000)
    assert np.array_equal(est.T_world_camera, T0) and est.pitch_rad is None
    assert start.done is False and none.done is True


def test_pitching_about_the_drive_wheels_keeps_the_wheel_contact_fixed():
    plant = make_plant("dracaena", seed=0)
    robot = SimRobot(plant, start=SimStart(0, 0.05, 0.0))
    T_bc = robot.config.T_body_camera
    T = pitched_start(robot.camera_pose(), T_bc, 0.05)
    T_body = T @ np.linalg.inv(T_bc)
    assert np.allclose(T_body[:3, 3], robot.body_pose()[:3, 3], atol=1e-12)  # the body origin stays
    _, turned = pose_distance(robot.camera_pose(), T)
    assert turned == pytest.approx(0.05, abs=1e-9)


def test_the_node_starts_at_the_pitch_its_tof_messages_measure():
    K = Intrinsics(fx=200.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)
    T_bc = SimRobot(make_plant("dracaena", seed=0), start=SimStart(0, 0.05, 0.0)).config.T_body_camera
    T0 = np.eye(4)
    T0[:3, 3] = [0.01, 0.0, 0.1]
    cfg = SlamConfig(initial_pose=tuple(T0.ravel()), start=StartConfig(nominal_pitch_rad=NOMINAL, wait_s=0.5))
    bus, keys = MemoryBus(), Keys()
    stamp0 = time.time_ns()
    d = 0.012 + 0.035 * np.tan(0.25)  # the body 0.03 rad further back than the nominal start
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, cfg)
        svc.start()  # the input workers
        for i in range(40):
            bus.put(keys.topic("robot/tof"), TofReading(stamp_ns=stamp0 - (40 - i) * 11_000_000, distance_m=d).encode())
        node.handle(Frame(seq=0, stamp_ns=stamp0, intrinsics=K, depth_scale=10000.0, depth=pyramid_depth(),
                          T_body_camera=T_bc))
    pose = [Pose.decode(p) for k, p in bus.sent if k == keys.topic("slam/pose")][0]
    expected = pitched_start(T0, T_bc, np.arctan2(d - 0.012, 0.035) - NOMINAL)
    assert np.allclose(pose.T_world_camera, expected, atol=1e-9)
    assert not np.allclose(pose.T_world_camera, T0, atol=1e-3)
