"""Pure parts of the bridge: action -> timed motion, motor unmixing, config validation, the
robot/state cadence."""

from __future__ import annotations

import time

import pytest

from common.errors import ConfigError
from common.config import load_config
from services.bridge.config import ActionConfig, BridgeConfig
from services.bridge.motion import MotionRejected, plan_motion, unmix
from services.bridge.protocol import Primitive
from common.motor_mix import mix

CFG = ActionConfig()  # 0.015 m/s and 1.25 rad/s at full command, 300 ms default motion


def test_magnitude_becomes_effort_over_the_duration():
    m = plan_motion("UP", 0.0027, 0.3, CFG)  # 2.7 mm in 300 ms = 0.6 of full speed
    assert (m.primitive, m.effort_permille, m.duration_ms) == (Primitive.UP, 600, 300)
    m = plan_motion("LEFT", 0.1875, 0.0, CFG)  # no duration given: motion_s
    assert (m.primitive, m.effort_permille, m.duration_ms) == (Primitive.LEFT, 500, 300)


def test_too_fast_stretches_and_too_slow_shortens():
    m = plan_motion("DOWN", 0.009, 0.3, CFG)  # needs 2x full speed: full speed for 600 ms
    assert (m.effort_permille, m.duration_ms) == (1000, 600)
    m = plan_motion("RIGHT", 0.01, 0.3, CFG)  # below min_effort: min effort, shorter
    assert m.effort_permille == 150 and m.duration_ms == round(0.01 / (1.25 * 0.15) * 1000)


def test_no_magnitude_runs_default_effort_and_stop_is_immediate():
    assert plan_motion("UP", 0.0, 0.5, CFG).effort_permille == 600
    s = plan_motion("STOP", 0.0, 0.0, CFG)
    assert (s.primitive, s.duration_ms) == (Primitive.STOP, 0)


@pytest.mark.parametrize("prim,mag,dur", [("JUMP", 0, 0.3), ("UP", float("nan"), 0.3), ("UP", -1.0, 0.3),
                                          ("UP", 0.1, 0.3), ("UP", 0.0, 2.5)])
def test_rejections_have_reasons(prim, mag, dur):
    with pytest.raises(MotionRejected) as exc:
        plan_motion(prim, mag, dur, CFG)
    assert str(exc.value)


def test_unmix_inverts_the_firmware_mix():
    for v, y, p in [(600, 0, 0), (0, -400, 0), (0, 0, 250), (300, 200, -100)]:
        assert unmix(*mix(v, y, p)) == pytest.approx((v / 1000, y / 1000, p / 1000))


def test_config_validation_names_the_problem():
    with pytest.raises(ConfigError, match="mode=sim"):
        load_config(BridgeConfig, overrides={"camera.source": "sim"})
    with pytest.raises(ConfigError, match="heartbeat"):
        load_config(BridgeConfig, overrides={"serial.heartbeat_s": "0.3"})
    with pytest.raises(ConfigError, match="camera.path"):
        load_config(BridgeConfig, overrides={"camera.source": "tum"})
    cfg = load_config(BridgeConfig, overrides={"mode": "sim", "camera.source": "sim", "serial.port": "loop://"},
                      env={"STEMBOT_BRIDGE_ACTIONS__SETTLE_S": "0.2"}, env_prefix="STEMBOT_BRIDGE_")
    assert cfg.actions.settle_s == 0.2 and cfg.serial.port == "loop://"


def test_a_turn_is_timed_for_the_stem_radius_it_is_made_on():
    from services.bridge.config import ActionConfig
    from services.bridge.motion import plan_motion
    cfg = ActionConfig()
    nominal = plan_motion("LEFT", 0.3, 0.5, cfg)
    thin = plan_motion("LEFT", 0.3, 0.5, cfg, radius_m=0.008)
    thick = plan_motion("LEFT", 0.3, 0.5, cfg, radius_m=0.016)
    # the wheels roll on the bark at yaw_surface_speed_m_s: the same angle on a stem twice as
    # thick is twice the travel (effort x duration), at half the turn rate
    work = lambda m: m.effort_permille * m.duration_ms
    assert work(thin) == pytest.approx(work(nominal), rel=0.01)   # 8 mm is the nominal stem
    assert work(thick) == pytest.approx(2 * work(thin), rel=0.01)
    assert thick.yaw_rate_rad_s == pytest.approx(cfg.yaw_surface_speed_m_s / 0.016)
    assert plan_motion("UP", 0.005, 0.5, cfg, radius_m=0.016).yaw_rate_rad_s == 0.0
    with pytest.raises(MotionRejected):
        plan_motion("LEFT", 0.3, 0.5, cfg, radius_m=float("nan"))


def test_bad_turn_radius_and_new_settings_are_refused_with_one_clear_error():
    from common.messages import Action
    from services.planner.config import HorizonConfig
    from services.semantics.mapper.config import MapperConfig
    from services.slam.config import LoopConfig, SlamConfig
    with pytest.raises(ValueError, match="radius_m"):
        Action(id="a", primitive="LEFT", magnitude=0.2, radius_m=-0.01)
    with pytest.raises(ConfigError, match="approach_on_map_m"):
        HorizonConfig(approach_on_map_m=-1.0).validate()
    with pytest.raises(ConfigError, match="resume_every_s"):
        MapperConfig(resume_every_s=0.0).validate()
    with pytest.raises(ConfigError, match="publish_min_correction"):
        SlamConfig(loop=LoopConfig(publish_min_correction_m=-1.0)).validate()


def test_every_state_from_the_nano_reaches_robot_state():
    """The Nano sends its state at ``state_hz``, and the bridge publishes robot/state at most that
    often. A packet arriving a little early must not be dropped as too soon: with the full period
    as the minimum gap, packets 99 ms apart were dropped every other time, and robot/state went
    200 ms stale (the container CI's network-cut check then dated a motor stop late)."""
    from services.bridge import protocol as P
    from services.bridge.config import BridgeConfig
    from services.bridge.core import BridgeCore, BridgeOutputs

    published = []
    core = BridgeCore(BridgeConfig(), BridgeOutputs(state=published.append))
    period = 1.0 / core.cfg.state_hz
    for i in range(8):
        core._on_packet(P.Packet(i, P.State(t_ms=i * 99)))
        time.sleep(period - 0.001)  # the Nano's clock runs a little fast against ours
    assert len(published) == 8
