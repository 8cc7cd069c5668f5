"""A mission's per-service settings: typed values checked against each service's config, rendered
once to the launcher's flags and to the compose environment (``app/mission_settings.py``)."""

from __future__ import annotations

import os

import pytest

import app.mission as mission_mod
from app.mission import MissionConfig, build_mission, mission_env, mission_services, mission_settings
from app.mission_settings import ServiceSettings, config_class, render_value
from common.config import config_dict, load_config, parse_sets
from common.errors import ConfigError


@pytest.fixture(scope="module")
def built():
    cfg = MissionConfig(plant="dracaena", out_dir="/tmp/stembot-mission-settings-test")
    plant, mission, T0 = build_mission(cfg)
    return cfg, mission, T0


class _NoLauncher:
    started = 0

    def __init__(self, *a, **kw) -> None:
        type(self).started += 1
        raise AssertionError("a launcher was built for a mission with a bad setting")


@pytest.mark.parametrize("bad", [
    {"camera_rate_hz": -1.0},                                   # the bridge's camera.rate_hz
    {"motion_s": 0.0},                                          # the planner's horizon.action_duration_s
    {"settings": {"planner": {"search.weight": "heavy"}}},      # not a number
    {"settings": {"planner": {"search.no_such_field": 1.0}}},   # not a setting
    {"settings": {"slam": {"anchor": "nowhere"}}},              # not one of its choices
    {"settings": {"navigator": {"rate_hz": 1.0}}},              # not a service
])
def test_a_bad_value_is_refused_before_any_process_starts(tmp_path, monkeypatch, bad):
    out = tmp_path / "mission"
    monkeypatch.setattr(mission_mod, "Launcher", _NoLauncher)
    with pytest.raises(ConfigError):
        mission_mod.run_mission(MissionConfig(plant="dracaena", out_dir=str(out), quiet=True, **bad))
    assert _NoLauncher.started == 0
    assert not out.exists(), "the mission touched its output folder before its settings were checked"


def test_the_error_names_the_service_and_the_field(built):
    cfg, mission, T0 = built
    cfg = MissionConfig(plant=cfg.plant, out_dir=cfg.out_dir, settings={"planner": {"search.weight": -2.0}})
    with pytest.raises(ConfigError, match=r"planner.*search\.weight"):
        mission_settings(cfg, mission, T0)


def test_settings_are_typed_values_not_text(built):
    settings = mission_settings(*built)
    assert set(settings) == {"slam", "segmenter", "mapper", "planner", "bridge"}
    assert isinstance(settings["slam"].values["initial_pose"], tuple)
    assert len(settings["slam"].values["initial_pose"]) == 16
    assert isinstance(settings["planner"].values["search.delta_a_voxels"], float)
    assert isinstance(settings["bridge"].values["sim.seed"], int)


def test_flags_and_environment_read_back_to_the_same_config(built):
    """Both renderings, parsed by the services' own resolution, give what the typed values give."""
    cfg, mission, T0 = built
    settings = mission_settings(cfg, mission, T0, state_dir="/var/lib/stembot")
    for name, s in settings.items():
        cls = config_class(name)
        typed = config_dict(s.check())
        args = s.launcher_args()
        assert args[::2] == ["--set"] * len(s.values)
        from_flags = load_config(cls, overrides=parse_sets(args[1::2]), env={})
        from_env = load_config(cls, env_prefix=f"STEMBOT_{name.upper()}_", env=s.env_vars())
        assert config_dict(from_flags) == typed, name
        assert config_dict(from_env) == typed, name


def test_the_launcher_and_the_compose_stack_get_the_same_settings(built, monkeypatch):
    cfg, mission, T0 = built
    monkeypatch.setattr(mission_mod, "build_mission", lambda c: (None, mission, T0))
    env = mission_env(cfg, state_dir=os.path.abspath(cfg.out_dir))
    from_specs: dict[str, str] = {}
    for spec in mission_services(cfg, mission, T0):
        for key, value in parse_sets(spec.args[1::2]).items():
            from_specs[f"STEMBOT_{spec.name.upper()}_{key.upper().replace('.', '__')}"] = value
    assert from_specs == env
    assert env["STEMBOT_PLANNER_RESUME_FILE"] == os.path.join(os.path.abspath(cfg.out_dir), "planner-goal.bin")


def test_a_mission_override_wins_over_the_missions_own_value(built):
    cfg, mission, T0 = built
    cfg = MissionConfig(plant=cfg.plant, out_dir=cfg.out_dir, settings={"planner": {"horizon.action_duration_s": 0.8}})
    planner = mission_settings(cfg, mission, T0)["planner"]
    assert planner.check().horizon.action_duration_s == 0.8
    assert "horizon.action_duration_s=0.8" in planner.launcher_args()


def test_render_value_round_trips_floats_exactly():
    for v in (0.1, 1 / 3, 2.5e-7, -11.459155902616466):
        assert float(render_value(v)) == v
    assert render_value(True) == "true" and render_value(None) == "none"
    with pytest.raises(ConfigError):
        render_value(float("nan"))
    with pytest.raises(ConfigError):
        ServiceSettings("planner", {"search.weight": object()}).launcher_args()
