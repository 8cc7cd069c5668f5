"""The bridge's settings check themselves through ``common.config.ConfigSection``: each section its
own ranges, the top level the combinations, all as one ``ConfigError`` naming the setting."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from common.config import ConfigSection, load_config
from common.errors import ConfigError
from services.bridge.config import BridgeConfig


def test_the_defaults_are_valid_and_every_section_is_a_config_section():
    cfg = load_config(BridgeConfig)
    assert isinstance(cfg, ConfigSection)
    assert all(isinstance(getattr(cfg, n), ConfigSection) for n in ("serial", "actions", "pid", "camera", "sim"))


@pytest.mark.parametrize("overrides, message", [
    ({"mode": "dream"}, "mode 'dream' is not one of hardware, sim"),
    ({"camera.source": "webcam"}, "camera.source 'webcam' is not one of"),
    ({"camera.source": "sim"}, "camera.source=sim needs mode=sim"),
    ({"camera.source": "tum"}, "camera.source=tum needs camera.path"),
    ({"camera.rate_hz": "0"}, "camera.rate_hz must be within"),
    ({"serial.heartbeat_s": "0.3"}, "serial.heartbeat_s must be within"),
    ({"actions.motion_s": "3.0"}, "actions.motion_s <= actions.max_motion_s"),
    ({"pid.setpoint_m": "0.5"}, "pid.setpoint_m must be within"),
    ({"mode": "sim", "sim.firmware": "verilog"}, "sim.firmware must be python or native"),
    ({"mode": "sim", "sim.stem_mesh": "stem.ply"}, "needs both sim.stem_mesh and sim.leaf_mesh"),
    ({"camera.depth_codec": "jpeg"}, "camera.depth_codec 'jpeg' is not one of raw, png"),
    ({"camera.width": "0"}, "camera.width must be a positive"),
    ({"serial.reconnect_max_s": "0.01"}, "serial.reconnect_max_s must be at least serial.reconnect_initial_s"),
    ({"serial.ack_retries": "-1"}, "serial.ack_retries must be >= 0"),
    ({"actions.yaw_surface_speed_m_s": "0"}, "actions.yaw_surface_speed_m_s must be a positive"),
    ({"state_hz": "-1"}, "state_hz must be a positive"),
])
def test_a_bad_setting_in_any_section_is_one_config_error(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        load_config(BridgeConfig, overrides=overrides)


def test_nested_sections_are_checked_after_their_parent():
    seen = []

    @dataclass
    class Leaf(ConfigSection):
        def check(self) -> None:
            seen.append("leaf")

    @dataclass
    class Top(ConfigSection):
        leaf: Leaf = field(default_factory=Leaf)

        def check(self) -> None:
            seen.append("top")

    Top().validate()
    assert seen == ["top", "leaf"]
