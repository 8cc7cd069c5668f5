import numpy as np
import pytest

from sim.errors import RobotError
from sim.meshing import leaf
from sim.plants import make_plant
from sim.robot import RobotConfig, RobotState, SimRobot
from sim.skeleton import Protrusion

from sim.sequence import hold_pitch as pd_pitch

DT = 1 / 90


def climb(robot, seconds, vertical=1.0, yaw=0.0, check=None):
    for _ in range(int(seconds * 90)):
        robot.step(DT, vertical, yaw, pd_pitch(robot))
        if check is not None:
            check(robot)


def test_stays_on_the_surface_through_a_90_degree_junction(junction90):
    robot = SimRobot(junction90, RobotState(0, 0.15, 0.0, None), seed=3)
    skel = junction90.skeleton
    errs, cams = [], []

    def check(r):
        errs.append(abs(skel.surface_distance(r.surface_point())))
        cams.append(r.camera_pose())

    climb(robot, 25, check=check)
    assert robot.segment == 1  # it took the branch
    assert robot.s > 0.15  # and rolled out along it
    assert max(errs) < 1e-6
    # Through the corner the body turned by 90 degrees, smoothly (no jump between 90 Hz steps).
    b_start, b_end = cams[0][:3, :3], cams[-1][:3, :3]
    turn = np.degrees(np.arccos(np.clip((np.trace(b_start.T @ b_end) - 1) / 2, -1, 1)))
    assert turn > 60
    steps = [np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)))
             for a, b in zip(cams[:-1], cams[1:])]
    # (the chord turns fastest as the upper wheels first meet the branch: a few degrees a step)
    assert max(steps) < 6.0
    # And back down onto the main stem.
    climb(robot, 40, vertical=-1.0, check=check)
    assert robot.segment == 0 and robot.stall_reason.startswith("base")
    assert max(errs) < 1e-6


def test_impossible_junction_is_refused(junction90):
    # The branch leaves sideways, through the plane of the wheels: |m . b| ~ 0.85 > 0.40.
    robot = SimRobot(junction90, RobotState(0, 0.15, 1.0, None), seed=3)
    climb(robot, 15)
    assert robot.stalled and robot.stall_reason.startswith("docking")
    assert robot.segment == 0 and robot.s < 0.30
    # Yaw round to face the branch, then it goes.
    for _ in range(400):
        robot.step(DT, 0.0, -1.0, pd_pitch(robot))
        if abs(robot.angle) < 0.05:
            break
    climb(robot, 10)
    assert robot.segment == 1


def test_branch_on_the_far_side_is_passed(junction90):
    robot = SimRobot(junction90, RobotState(0, 0.15, np.pi, None), seed=3)
    climb(robot, 25)
    assert robot.segment == 0 and robot.s > 0.4
    assert robot.stall_reason == "stem tip"


def test_fork_takes_the_branch_on_the_robots_side(olea):
    skel = olea.skeleton
    kids = [j for j in skel.junctions() if j.parent == 0]
    seg0 = skel[0]
    _, t, n, b, _ = seg0.frame_at(seg0.length)
    for j in kids:
        u = j.direction - np.dot(j.direction, t) * t
        ang = float(np.arctan2(np.dot(u, b), np.dot(u, n)))
        robot = SimRobot(olea, RobotState(0, seg0.length - 0.08, ang, None), seed=1)
        errs = []
        climb(robot, 14, check=lambda r: errs.append(abs(skel.surface_distance(r.surface_point()))))
        assert robot.segment == j.child
        assert max(errs) < 2e-3  # a bent trunk and tapering radii; no leaving the surface


def test_torque_limit_stalls_on_a_high_protrusion_and_not_on_a_low_one():
    high = make_plant("bench_16mm", protrusions=[Protrusion(0, 0.25, 0.0, 0.005, 0.004)])
    robot = SimRobot(high, RobotState(0, 0.1, 0.0, None), seed=2)
    climb(robot, 20)
    assert robot.stalled and "torque" in robot.stall_reason
    assert robot.s + robot.config.wheel_base < 0.25
    # Beside the bump (on the other side of the stem) the robot climbs past it.
    robot = SimRobot(high, RobotState(0, 0.1, np.pi, None), seed=2)
    climb(robot, 20)
    assert robot.s > 0.3
    low = make_plant("bench_16mm", protrusions=[Protrusion(0, 0.25, 0.0, 0.002, 0.004)])
    robot = SimRobot(low, RobotState(0, 0.1, 0.0, None), seed=2)
    climb(robot, 20)
    assert robot.s > 0.3


def test_pitch_drifts_back_when_uncorrected_and_a_pd_holds_it():
    plant = make_plant("bench_20mm")
    free = SimRobot(plant, RobotState(0, 0.1, 0.0, None), seed=4)
    d0 = free.tof_distance_m()
    for _ in range(90):
        free.step(DT, 0.0, 0.0, 0.0)
    assert free.pitch > free.config.initial_pitch + 0.1
    assert free.tof_distance_m() is None or free.tof_distance_m() > d0 + 0.002
    for _ in range(400):
        free.step(DT, 1.0, 0.0, 0.0)
    assert not free.contact  # tipped back: the upper wheels left the stem
    s = free.s
    free.step(DT, 1.0, 0.0, 0.0)
    assert free.s == s  # no traction without contact
    held = SimRobot(plant, RobotState(0, 0.1, 0.0, None), seed=4)
    readings = []
    for _ in range(900):
        held.step(DT, 1.0, 0.0, pd_pitch(held))
        readings.append(held.tof_distance_m())
    assert held.contact
    assert abs(np.mean(readings[-300:]) - 0.020) < 0.003
    # Commanding pitch positive tilts the body away from the stem: a longer ToF range.
    pos = SimRobot(plant, RobotState(0, 0.1, 0.0, 0.05), seed=4, config=RobotConfig(pitch_drift=0, pitch_instability=0, pitch_noise=0))
    d_before = pos.tof.measure(pos.scene, *pos.tof_ray())
    for _ in range(30):
        pos.step(DT, 0.0, 0.0, 1.0)
    assert pos.tof.measure(pos.scene, *pos.tof_ray()) > d_before + 0.002


def test_yaw_is_counter_clockwise_seen_from_the_tip_and_motions_have_slip():
    plant = make_plant("bench_33mm")
    robot = SimRobot(plant, RobotState(0, 0.1, 0.0, None), seed=5)
    p0 = robot.surface_point()
    assert p0[0] > 0.016 and abs(p0[1]) < 1e-9  # angle 0 is world +x on a vertical stem
    for _ in range(90):
        robot.step(DT, 0.0, 1.0, pd_pitch(robot))
    p1 = robot.surface_point()
    assert robot.angle > 0.3 and p1[1] > 0.005  # +x towards +y: counter-clockwise from above
    assert abs(np.linalg.norm(p1[:2]) - 0.0165) < 1e-6
    a = SimRobot(plant, RobotState(0, 0.1, 0.0, None), seed=1)
    b = SimRobot(plant, RobotState(0, 0.1, 0.0, None), seed=2)
    climb(a, 5)
    climb(b, 5)
    assert a.s != b.s  # slip noise differs per seed
    nominal = 5 * a.config.vertical_speed
    assert abs((a.s - 0.1) - nominal) / nominal < 0.2


def test_camera_looks_up_the_stem_from_a_fixed_mount(junction90):
    robot = SimRobot(junction90, RobotState(0, 0.1, 0.0, None))
    Twc = robot.camera_pose()
    assert np.allclose(Twc, robot.body_pose() @ robot.config.T_body_camera)
    z_cam = Twc[:3, 2]
    assert z_cam[2] > 0.8  # looking up along the stem
    # A point on the stem axis 20 cm ahead projects into the image.
    p = np.array([0, 0, 0.3, 1.0])
    pc = np.linalg.inv(Twc) @ p
    assert pc[2] > 0.1 and abs(pc[0] / pc[2]) < 0.5 and abs(pc[1] / pc[2]) < 0.5


def test_tof_range_rate_and_leaf_occlusion():
    plant = make_plant("bench_20mm")
    robot = SimRobot(plant, RobotState(0, 0.2, 0.0, None), seed=7)
    first = robot.tof.samples
    for _ in range(90):
        robot.step(1 / 900, 0.0, 0.0, pd_pitch(robot))
    assert 8 <= robot.tof.samples - first <= 10  # ~90 Hz whatever the step rate
    d_stem = robot.tof_distance_m()
    assert 0.010 < d_stem < 0.030
    assert not robot.tof.occluded
    # A leaf hanging between the sensor and the stem.
    o, d = robot.tof_ray()
    mid = o + d * 0.006
    plant2 = make_plant("bench_20mm")
    plant2.parts.append(leaf(mid - np.array([0, 0, 0.02]), [0, 0, 1], [1, 0, 0], 0.05, 0.03, "lanceolate",
                             "leaf_olive", droop=0.0, fold=0.0))
    occ = SimRobot(plant2, RobotState(0, 0.2, 0.0, None), seed=7)
    occ.step(DT, 0.0, 0.0, 0.0)
    assert occ.tof.occluded
    assert occ.tof_distance_m() is not None and occ.tof_distance_m() < d_stem - 0.003
    # Beyond the stem tip the beam finds nothing within range.
    tip = SimRobot(plant, RobotState(0, plant.skeleton[0].length - 0.011, 0.0, None))
    assert tip.tof_distance_m() is None


def test_bad_input_raises_robot_error(junction90):
    with pytest.raises(RobotError):
        SimRobot(junction90, RobotState(5, 0.1, 0.0))
    with pytest.raises(RobotError):
        SimRobot(junction90, RobotState(0, 2.0, 0.0))
    r = SimRobot(junction90)
    with pytest.raises(RobotError):
        r.step(float("nan"), 0, 0, 0)
    with pytest.raises(RobotError):
        r.step(0.01, float("inf"), 0, 0)
    r.step(0.01, 5.0, -5.0, 0.0)  # commands are clamped to [-1, 1]
