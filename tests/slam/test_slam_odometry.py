"""Command odometry as the motion prior: a bare stem (degenerate geometry) stays tracked.

The commands are what the climb controller told the simulated motors (recorded the way the
bridge's robot/state reports them), never the simulator's pose: SLAM sees depth frames and
commands only. Without the prior the same view is ``lost`` (test_slam_sim_accuracy.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.slam.backend import DepthFrame
from services.slam.config import SlamConfig
from services.slam.evaluation import evaluate
from services.slam.fast_backend import FastBackend
from services.slam.odometry import CommandMotion, CommandOdometry, body_motion_in_camera

sequence = pytest.importorskip("sim.sequence")


class Recording(sequence.ClimbController):
    """The climb controller, recording each (time, vertical, yaw) command it gives; ``steer``
    may replace the climb's (vertical, yaw)."""

    def __init__(self, *a, t0_ns: int, **k) -> None:
        super().__init__(*a, **k)
        self.t0_ns, self.log = t0_ns, []

    def steer(self, robot, dt, v, y):
        return v, y

    def command(self, robot, dt):
        v, y, p = super().command(robot, dt)
        v, y = self.steer(robot, dt, v, y)
        self.log.append((self.t0_ns + int(round(robot.time * 1e9)), v, y))
        return v, y, p


def replay_with_commands(frames, ctl: Recording):
    """Each simulated frame through a FastBackend (started at the first frame's pose) with the
    commands ``ctl`` gave up to its stamp as the odometry: yields (frame, estimate, backend)."""
    odo, backend, fed = CommandOdometry(), None, 0
    for f in frames:
        if backend is None:
            backend = FastBackend(SlamConfig(initial_pose=tuple(f.T_world_camera.ravel())))
        while fed < len(ctl.log) and ctl.log[fed][0] <= f.stamp_ns:
            odo.add(*ctl.log[fed])
            fed += 1
        frame = DepthFrame(seq=f.seq, stamp_ns=f.stamp_ns, depth=f.depth, intrinsics=f.intrinsics,
                           depth_scale=f.depth_scale)
        yield f, backend.process(frame, odometry=CommandMotion(odo, f.T_body_camera)), backend


def test_integration_is_sample_and_hold_and_says_none_without_samples():
    o = CommandOdometry()
    assert o.integrate(0, 10) is None
    o.add(0, 1.0, 0.0)
    o.add(500_000_000, 0.0, 1.0)
    s, a = o.integrate(0, 1_000_000_000)
    assert s == pytest.approx(0.5 * 0.015) and a == pytest.approx(0.5 * 1.25)
    # a frame just before the first sample (SLAM subscribed a moment after the bridge's frames):
    # the first command is held back to it, so a bare first view still has a motion prior ...
    assert o.integrate(-100_000_000, 0) == pytest.approx((0.1 * 0.015, 0.0))
    # ... but not from further back than a gap the stream may have (no prior: None)
    far = -int((o.config.max_gap_s + 0.1) * 1e9)
    assert o.integrate(far, 0) is None
    # a turn about the stem axis 8 mm behind the contact moves the contact sideways by r sin(a)
    D = body_motion_in_camera(0.0, 0.3, 0.008, np.eye(4))
    assert D[1, 3] == pytest.approx(0.008 * np.sin(0.3))


@pytest.mark.parametrize("plant", ["bench_20mm", "bench_16mm"])
def test_bare_stem_is_tracked_with_the_commanded_motion(plant):
    t0 = sequence.T0_NS
    ctl = Recording(setpoint_m=0.020, t0_ns=t0)
    frames = list(sequence.climb_sequence(plant, n_frames=30, fps=15.0, controller=ctl, t0_ns=t0))
    states, est = [], []
    for f, e, _ in replay_with_commands(frames, ctl):
        states.append((e.state.value, e.reason))
        est.append((f.stamp_ns, e.T_world_camera))
    assert all(s == "ok" for s, _ in states), states
    gt = [(f.stamp_ns, f.T_world_camera) for f in frames]
    err = evaluate(est, gt)
    climbed = np.linalg.norm(frames[-1].T_world_camera[:3, 3] - frames[0].T_world_camera[:3, 3])
    assert climbed > 0.02
    # dead reckoning along the axis: within 15 % of the climb, not the whole climb
    drift = np.linalg.norm(est[-1][1][:3, 3] - gt[-1][1][:3, 3])
    print(f"{plant}: climbed {climbed * 1e3:.1f} mm, end error {drift * 1e3:.2f} mm, ATE {err.ate_rmse_m * 1e3:.2f} mm")
    assert drift < 0.15 * climbed, (drift, climbed)
    assert err.ate_rmse_m < 0.004


def test_a_frame_waits_for_the_motor_state_that_covers_it():
    import threading
    import time

    from services.slam.odometry import CommandOdometry, OdometryConfig

    odo = CommandOdometry(OdometryConfig(sync_wait_s=5.0))
    assert odo.wait_cover(10, 0.01) is False  # no state ever: nothing to wait for
    odo.add(1_000_000_000, 0.0, 0.0)
    late = threading.Timer(0.2, lambda: odo.add(1_100_000_000, 0.0, 1.0))
    late.start()
    t0 = time.monotonic()
    assert odo.wait_cover(1_050_000_000) is True  # returned when the covering sample came
    assert time.monotonic() - t0 < 4.0
    late.join()
    # the turn commanded from 1.1 s on is in the interval's motion, not lost to a zero hold
    slide, turn = odo.integrate(1_000_000_000, 1_200_000_000)
    assert turn > 0.1
    # a stream that stopped long ago is not waited for
    assert odo.wait_cover(5_000_000_000, 5.0) is False


def test_the_turn_rate_the_bridge_reports_integrates_the_yaw():
    o = CommandOdometry()
    o.add(0, 0.0, 1.0, 0.5)        # the bridge timed this turn at 0.5 rad/s (a thick stem)
    o.add(1_000_000_000, 0.0, 0.0)  # stopped; no rate given: the nominal (irrelevant at yaw 0)
    assert o.integrate(0, 1_000_000_000)[1] == pytest.approx(0.5)
    o2 = CommandOdometry()
    o2.add(0, 0.0, 1.0)             # no rate (an older bridge): the configured nominal
    assert o2.integrate(0, 1_000_000_000)[1] == pytest.approx(1.25)


def _slide(d: np.ndarray, turn: float = 0.0) -> np.ndarray:
    from common.se3 import se3_exp

    T = se3_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, turn])) if turn else np.eye(4)
    T[:3, 3] = d
    return T


def test_the_slide_axis_is_learnt_from_registered_slides_and_turns_the_commanded_motion():
    from services.slam.odometry import SlideAxis

    lean = 0.28  # the simulator's body leans ~0.2-0.3 rad on the stem
    cmd_dir = np.array([0.0, 0.0, 1.0])
    true_dir = np.array([np.sin(lean), 0.0, np.cos(lean)])
    axis = SlideAxis()
    probe = _slide(0.001 * cmd_dir)
    assert np.allclose(axis.correct(probe), probe)  # nothing learnt yet: as commanded
    rng = np.random.default_rng(0)
    for i in range(40):  # up and down slides of ~1 mm, registration noise 0.05 mm
        s = 0.001 if i % 3 else -0.0008
        axis.observe(_slide(s * cmd_dir), _slide(s * true_dir + rng.normal(0, 5e-5, 3)))
        axis.observe(_slide(0.0005 * cmd_dir, turn=0.1), _slide(np.array([0.01, 0.0, 0.0])))  # turns: ignored
    assert axis.angle_rad == pytest.approx(lean, abs=0.02)
    moved = axis.correct(_slide(0.05 * cmd_dir))[:3, 3]
    assert np.linalg.norm(moved - 0.05 * true_dir) < 0.05 * 0.02  # 5 cm of dead reckoning: < 1 mm off
    turned = axis.correct(_slide(np.zeros(3), turn=0.5))
    assert np.allclose(turned[:3, :3] @ true_dir, true_dir, atol=0.02)  # a turn about the leaning axis
    # a registration far off the commanded direction is no lean: the command stays as it is
    wild = SlideAxis()
    for _ in range(30):
        wild.observe(_slide(0.001 * cmd_dir), _slide(np.array([0.001, 0.0, 0.0])))
    assert wild.angle_rad == 0.0


def test_a_climb_under_a_branch_is_carried_through_the_blind_stretch_and_maps_the_view_after_the_turn():
    """The junction bench: climbing straight up to 6 cm below the branch, the branch comes
    nearer than SLAM's 7 cm depth floor ~5 cm before the top and fills the view, so the last stretch is
    dead reckoning; the turn there then shows the stem's far side, which the map does not hold.
    With the commanded slide along body z (the body leans ~0.28 rad) the blind stretch ended
    ~20 mm off and, with a 3 cm budget, ``lost`` for good (the CI's junction mission)."""
    t0 = sequence.T0_NS

    class UpThenTurn(Recording):
        phase, yawed = "up", 0.0

        def steer(self, robot, dt, v, y):
            if self.phase == "up":
                self.phase = "turn" if robot.body_pose()[2, 3] >= 0.24 else "up"
                return 1.0, 0.0
            if self.phase == "turn":
                self.yawed += 1.25 * dt
                self.phase = "done" if self.yawed >= 0.9 else "turn"
                return 0.0, 1.0
            return 0.0, 0.0

    ctl = UpThenTurn(setpoint_m=0.020, t0_ns=t0)
    rows = []
    frames = sequence.climb_sequence("bench_junction90", n_frames=260, fps=15.0, controller=ctl, t0_ns=t0)
    for f, e, backend in replay_with_commands(frames, ctl):
        rows.append((ctl.phase, e, np.linalg.norm(e.T_world_camera[:3, 3] - f.T_world_camera[:3, 3])))
        if ctl.phase == "done":
            break
    assert ctl.phase == "done"
    states = [e.state.value for _, e, _ in rows]
    assert "lost" not in states, [(e.seq, e.reason) for _, e, _ in rows if e.state.value == "lost"][:3]
    blind = [(ph, err) for ph, e, err in rows if e.dead_reckoning]
    assert sum(ph == "up" for ph, _ in blind) >= 20  # the stretch under the branch was blind
    top = [err for ph, _, err in rows if ph == "up"][-1]
    assert top < 0.005, top  # 5 cm of dead reckoning along the learnt axis
    assert any("new view mapped" in (e.reason or "") for _, e, _ in rows)
    assert rows[-1][1].inliers >= 40  # registering again against the view mapped after the turn
    assert backend.slide_axis.angle_rad == pytest.approx(0.28, abs=0.08)


def test_a_turn_is_corrected_about_the_body_origin_where_the_body_leans():
    """The simulator's robot, leaning ~0.29 rad on the junction bench's stem: the commanded turn
    turned onto the learnt axis about the body origin matches the camera's real motion; about
    the camera origin the turn's axis lands ~5 mm away from the stem."""
    from common.se3 import inv
    from services.slam.odometry import SlideAxis
    from sim.plants import make_plant
    from sim.robot import RobotState, SimRobot

    robot = SimRobot(make_plant("bench_junction90", 0), start=RobotState(0, 0.10, 0.0, None), seed=0)
    dt, Tbc = 1 / 90, robot.config.T_body_camera
    for _ in range(200):
        robot.step(dt, 0.0, 0.0, sequence.hold_pitch(robot))
    assert robot.pitch > 0.2
    camera = lambda: robot.body_pose() @ Tbc  # noqa: E731
    T0, s0 = camera(), robot.s
    for _ in range(60):
        robot.step(dt, 1.0, 0.0, sequence.hold_pitch(robot))
    axis = SlideAxis()
    for _ in range(20):
        axis.observe(body_motion_in_camera(robot.s - s0, 0.0, 0.008, Tbc), inv(T0) @ camera())
    T0, a0 = camera(), robot.angle
    for _ in range(30):
        robot.step(dt, 0.0, 1.0, sequence.hold_pitch(robot))
    real = inv(T0) @ camera()
    commanded = body_motion_in_camera(0.0, robot.angle - a0, 0.008, Tbc)
    about_body = axis.correct(commanded, inv(Tbc)[:3, 3])
    about_camera = axis.correct(commanded)
    assert np.linalg.norm(about_body[:3, 3] - real[:3, 3]) < 0.001
    assert np.linalg.norm(about_camera[:3, 3] - real[:3, 3]) > 0.003
    assert np.allclose(about_body[:3, :3], real[:3, :3], atol=0.01)


def test_a_thin_bare_stem_starts_a_map_at_once_with_the_commanded_motion():
    """A 7 mm stem leaves fewer points than the tracker's floor for views with structure; with
    the robot's commands holding what the view leaves unobserved, the map starts at the first
    frame instead of waiting for a view that never comes (the traversal bench's thinnest stem)."""
    plant = "bench_7mm"
    t0 = sequence.T0_NS
    ctl = Recording(setpoint_m=0.020, t0_ns=t0)
    frames = list(sequence.climb_sequence(plant, n_frames=20, fps=15.0, controller=ctl, t0_ns=t0))
    without = FastBackend(SlamConfig(initial_pose=tuple(frames[0].T_world_camera.ravel())))
    f0 = frames[0]
    first = without.process(DepthFrame(seq=f0.seq, stamp_ns=f0.stamp_ns, depth=f0.depth, intrinsics=f0.intrinsics,
                                       depth_scale=f0.depth_scale))
    assert first.state.value == "lost" and "too few points" in first.reason  # no commands: it waits
    states, est = [], []
    for f, e, _ in replay_with_commands(frames, ctl):
        states.append((e.state.value, e.reason))
        est.append((f.stamp_ns, e.T_world_camera))
    assert states[0][0] == "ok", states[0]
    assert sum(s == "ok" for s, _ in states) >= len(states) - 1, states
    err = evaluate(est, [(f.stamp_ns, f.T_world_camera) for f in frames])
    assert err.ate_rmse_m < 0.005
