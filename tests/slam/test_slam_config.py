import pytest

from common.errors import ConfigError
from services.slam.config import SlamConfig, preset_config, resolve_config


def test_presets_scale_with_range():
    d405, room = preset_config("d405"), preset_config("room")
    assert d405 == SlamConfig()
    assert d405.preprocess.max_range_m <= 0.5 < room.preprocess.max_range_m
    # Every length of the room preset is larger: the pipeline scales, it is not retuned.
    for a, b in [(d405.preprocess.voxel_m, room.preprocess.voxel_m),
                 (d405.registration.max_correspondence_m, room.registration.max_correspondence_m),
                 (d405.registration.kernel_m, room.registration.kernel_m),
                 (d405.keyframes.translation_m, room.keyframes.translation_m),
                 (d405.loop.radius_m, room.loop.radius_m)]:
        assert b >= 5 * a


def test_file_env_and_overrides_in_order(tmp_path):
    f = tmp_path / "slam.toml"
    f.write_text('[preprocess]\nvoxel_m = 0.005\n[loop]\nenabled = false\n')
    env = {"STEMBOT_SLAM_PREPROCESS__VOXEL_M": "0.006", "STEMBOT_SLAM_PRESET": "room"}
    cfg = resolve_config(file=str(f), env=env, overrides={"registration.method": "gicp"})
    assert cfg.preset == "room" and cfg.preprocess.max_range_m == 4.0  # room sections
    assert cfg.preprocess.voxel_m == 0.006  # the environment beats the file
    assert cfg.loop.enabled is False and cfg.registration.method == "gicp"
    assert resolve_config(env={}, overrides={"relocalisation.max_correspondence_m": "0.03,0.01"}
                          ).relocalisation.max_correspondence_m == (0.03, 0.01)


@pytest.mark.parametrize("overrides", [
    {"preprocess.min_range_m": "0.6"},
    {"registration.method": "ndt"},
    {"preprocess.voxel_m": "-1"},
    {"nonsense": "1"},
    {"initial_pose": "1,0,0"},
    {"odometry.blind_max_m": "-0.01"},
    {"odometry.slide_axis_max_rad": "2"},
])
def test_bad_settings_raise_config_error(overrides):
    with pytest.raises(ConfigError):
        resolve_config(env={}, overrides=overrides)


def test_unknown_preset():
    with pytest.raises(ConfigError):
        preset_config("moon")


def test_every_section_has_the_common_config_shape_and_the_d405_defaults_come_from_common():
    import dataclasses

    from common import d405
    from common.config import ConfigSection
    from services.slam.pin.config import PinConfig

    cfg = SlamConfig()
    sections = [cfg] + [getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                        if dataclasses.is_dataclass(getattr(cfg, f.name))]
    assert all(isinstance(s, ConfigSection) for s in sections), [type(s).__name__ for s in sections]
    assert isinstance(cfg.odometry.surface, ConfigSection) and isinstance(cfg.pin, PinConfig)
    assert (cfg.preprocess.min_range_m, cfg.preprocess.max_range_m) == (d405.NEAR_M, d405.FAR_M)
    # a nested section's own check runs through the top level's validate()
    bad = dataclasses.replace(cfg, keyframes=dataclasses.replace(cfg.keyframes, min_overlap=2.0))
    with pytest.raises(ConfigError, match="min_overlap"):
        bad.validate()
    with pytest.raises(ConfigError, match="knn"):
        dataclasses.replace(cfg, pin=dataclasses.replace(cfg.pin, knn=0)).validate()
