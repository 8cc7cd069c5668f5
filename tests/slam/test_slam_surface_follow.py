"""Blind stretches along the mapped surface: the junction pivot at the live camera's frame rate.

The junction bench's mission climbs straight into the inner corner under a 90-degree branch:
the branch comes nearer than SLAM's 7 cm depth floor ~5 cm before the corner (the view is blind),
then the robot pivots onto the branch's underside, its body riding the chord between its wheel
pairs, and the pitch loop leans it in by ~0.35 rad. Carried as a straight slide along the learnt
axis the pose ended the pivot ~40 mm and ~20 degrees off, ``lost`` for good (the bench's
``tracking_lost``, 0/2). Following the contact line the map holds, with the commanded pitch,
it stays within a few millimetres. The commands are the controller's (what robot/state reports),
never the simulator's pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.slam.backend import DepthFrame
from services.slam.config import SlamConfig
from services.slam.fast_backend import FastBackend
from common.se3 import pose_distance
from services.slam.odometry import CommandMotion, CommandOdometry
from services.slam.surface_follow import SurfaceFollowConfig, SurfacePath

sequence = pytest.importorskip("sim.sequence")
FPS = 7.0  # the live camera under load on the 2-core machine: 6-9 Hz


class StraightUp(sequence.ClimbController):
    """Full climb command, no yaw, the ToF pitch loop as the controller has it; records
    (stamp, vertical, yaw, rate, pitch) as the bridge's robot/state would."""

    def __init__(self, t0_ns: int) -> None:
        super().__init__(setpoint_m=0.020)
        self.t0_ns, self.log = t0_ns, []

    def command(self, robot, dt):
        _, _, p = super().command(robot, dt)
        self.log.append((self.t0_ns + int(round(robot.time * 1e9)), 1.0, 0.0, 0.0, p))
        return 1.0, 0.0, p


def run_pivot(config: SlamConfig, n_frames: int):
    from sim.missions import traversal_mission
    from sim.plants import make_plant
    from sim.robot import RobotState

    plant = make_plant("bench_junction90", 0)
    m = traversal_mission(plant, "junction")
    ctl = StraightUp(sequence.T0_NS)
    frames = sequence.climb_sequence(plant, n_frames=n_frames, fps=FPS, controller=ctl,
                                     start=RobotState(m.start_segment, m.start_s, m.start_angle, None))
    odo, backend, fed, rows = CommandOdometry(), None, 0, []
    for f in frames:
        if backend is None:
            backend = FastBackend(replace(config, initial_pose=tuple(f.T_world_camera.ravel())))
        while fed < len(ctl.log) and ctl.log[fed][0] <= f.stamp_ns:
            odo.add(*ctl.log[fed])
            fed += 1
        e = backend.process(DepthFrame(seq=f.seq, stamp_ns=f.stamp_ns, depth=f.depth, intrinsics=f.intrinsics,
                                       depth_scale=f.depth_scale), odometry=CommandMotion(odo, f.T_body_camera))
        rows.append((f, e, *pose_distance(e.T_world_camera, f.T_world_camera)))
    return rows


def test_the_junction_pivot_is_dead_reckoned_along_the_mapped_surface():
    rows = run_pivot(SlamConfig(), 108)
    pivoting = [r for r in rows if r[0].robot_state["transition"] is not None]
    assert len(pivoting) >= 8  # the sequence reaches well into the pivot
    assert all(e.state.value != "lost" for _, e, _, _ in rows), [(e.seq, e.reason) for _, e, _, _ in rows
                                                                  if e.state.value == "lost"][:3]
    assert any("along the mapped surface" in (e.reason or "") for _, e, _, _ in pivoting)
    worst_m = max(dt for _, _, dt, _ in rows)
    worst_rad = max(dr for _, _, _, dr in rows)
    assert worst_m < 0.008 and worst_rad < np.radians(7), (worst_m, np.degrees(worst_rad))


def test_the_straight_slide_is_what_lost_the_pivot():
    """The same frames with the old straight slide: the failure the bench saw, reproduced."""
    cfg = SlamConfig()
    cfg = replace(cfg, odometry=replace(cfg.odometry, surface=SurfaceFollowConfig(enabled=False),
                                        pitch_rate_rad_s=0.0))
    rows = run_pivot(cfg, 108)
    end = rows[-1]
    assert end[1].state.value == "lost" or end[2] > 0.02, (end[1].state.value, end[2])


def test_the_contact_line_turns_round_an_inner_corner_and_the_body_rides_its_chord():
    """A face along +a meeting a second face square to it at a = 0.1 m (an inner corner): the
    body with its drive wheels 0.07 m up stands with its upper wheels on the second face, turned
    by acos(0.03 / 0.05); past the mapped faces there is no pose."""
    a = np.arange(0.0, 0.1, 0.002)
    face = np.stack([a, np.zeros_like(a), np.zeros_like(a)], 1)          # world x = slide, z = normal
    b = np.arange(0.0, 0.15, 0.002)
    under = np.stack([np.full_like(b, 0.1), np.zeros_like(b), b], 1)
    pts = np.concatenate([face, under])
    pts = np.concatenate([pts + [0, dy, 0] for dy in (-0.002, 0.0, 0.002)])
    # body: x = normal (world z), z = slide (world x); camera = body (T_body_camera = I)
    T_wb = np.eye(4)
    T_wb[:3, :3] = np.column_stack([[0, 0, 1], [0, -1, 0], [1, 0, 0]])
    path = SurfacePath(SurfaceFollowConfig(), T_wb, np.eye(4), np.array([0.0, 0.0, 1.0]), pts)
    T = path.camera_pose(0.07)
    assert T is not None
    heading = T[:3, 2]
    expected = np.arccos(0.03 / 0.05)
    assert np.arctan2(heading[2], heading[0]) == pytest.approx(expected, abs=0.12)
    assert T[0, 3] == pytest.approx(0.07, abs=0.006)
    assert path.camera_pose(0.3) is None
