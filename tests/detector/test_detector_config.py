"""The detector's settings are on the common config shape: ``DetectorConfig`` at the top, every
section a ``ConfigSection`` that checks itself, one ``ConfigError`` naming the setting, and the
stereo-noise defaults taken from the D405's specifications."""

from __future__ import annotations

import dataclasses

import pytest

from common import d405
from common.config import ConfigSection, load_config
from common.errors import ConfigError
from services.semantics.detector.config import DetectorConfig


def _sections(cfg):
    yield cfg
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            yield from _sections(value)


def test_the_defaults_are_valid_and_every_section_is_a_config_section():
    cfg = load_config(DetectorConfig)
    assert all(isinstance(s, ConfigSection) for s in _sections(cfg))


def test_the_stereo_noise_defaults_are_the_d405s():
    cfg = DetectorConfig()
    for section in (cfg.detector.blob, cfg.fusion):
        assert (section.stereo_baseline_m, section.disparity_sigma_px) == (d405.BASELINE_M, d405.SUBPIXEL_SIGMA_PX)
        # sigma_z = z^2 sigma_d / (f B): doubling the depth quadruples it, doubling f halves it
        s = section.depth_sigma_m(0.2, 300.0)
        assert s == pytest.approx(0.2 ** 2 * d405.SUBPIXEL_SIGMA_PX / (300.0 * d405.BASELINE_M))
        assert section.depth_sigma_m(0.4, 300.0) == pytest.approx(4 * s)
        assert section.depth_sigma_m(0.2, 600.0) == pytest.approx(s / 2)


def test_a_setting_resolves_into_its_section():
    cfg = load_config(DetectorConfig, overrides={"detector.blob.stereo_baseline_m": "0.05", "fusion.gate_sigma": "2"},
                      env={"STEMBOT_DETECTOR_MAX_RATE_HZ": "2"}, env_prefix="STEMBOT_DETECTOR_")
    assert cfg.detector.blob.stereo_baseline_m == 0.05 and cfg.fusion.stereo_baseline_m == d405.BASELINE_M
    assert cfg.fusion.gate_sigma == 2.0 and cfg.max_rate_hz == 2.0


@pytest.mark.parametrize("overrides, message", [
    ({"detector.backend": "yolo"}, "detector.backend 'yolo' is not one of blob, model"),
    ({"detector.backend": "model"}, "detector.model.path: the model backend needs a local TorchScript file"),
    ({"detector.blob.stereo_baseline_m": "0"}, "detector.blob.stereo_baseline_m must be a positive"),
    ({"fusion.disparity_sigma_px": "-0.1"}, "fusion.disparity_sigma_px must be a positive"),
    ({"detector.blob.max_depth_m": "0.01"}, "detector.blob.min_depth_m and max_depth_m"),
    ({"detector.blob.min_delta_e": "0"}, "detector.blob.min_delta_e must be a positive"),
    ({"detector.blob.aphid.body_mm": "[3, 1]"}, "need 0 < body_mm"),
    ({"detector.model.min_score": "2"}, "detector.model.min_score: need 0-1"),
    ({"fusion.gate_sigma": "0"}, "fusion.gate_sigma must be > 0"),
    ({"max_rate_hz": "0"}, "max_rate_hz must be a positive"),
    ({"pose_wait_s": "-1"}, "pose_wait_s: need >= 0"),
])
def test_a_bad_setting_in_any_section_is_one_config_error(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(DetectorConfig, overrides=overrides)
