"""The segmenter's config: its defaults come from the stack's shared facts, and every section
checks itself through the common ``ConfigSection`` base."""

import math

import numpy as np
import pytest

from common import d405, labels, robot_geometry
from common.config import ConfigSection, load_config
from common.errors import ConfigError
from services.semantics.segmenter.backends.geometric import GeometricSegmenter
from services.semantics.segmenter.config import (GeometricConfig, OwnStemConfig, SamClipConfig,
                                                 SegmenterBackendConfig, SegmenterConfig)
from services.semantics.segmenter.own_stem import contact_line
from services.semantics.segmenter.vocabulary import CLASS_TO_GT, GT_NAMES, to_gt_ids, VOCABULARY


def test_every_section_is_a_config_section():
    for cls in (SegmenterConfig, SegmenterBackendConfig, GeometricConfig, OwnStemConfig, SamClipConfig):
        assert issubclass(cls, ConfigSection)


def test_contact_line_is_where_the_shared_mount_puts_the_stem():
    k = d405.intrinsics(*d405.DEFAULT_MODE)
    heights = np.array([0.08, 0.15, 0.3])
    u, v, z = contact_line(k, OwnStemConfig(), heights)
    T = robot_geometry.default_T_body_camera()
    p_cam = (np.stack([np.zeros(3), np.zeros(3), heights], 1) - T[:3, 3]) @ T[:3, :3]
    assert np.allclose(z, p_cam[:, 2])
    assert np.allclose(u, k.fx * p_cam[:, 0] / p_cam[:, 2] + k.cx)
    assert np.allclose(v, k.fy * p_cam[:, 1] / p_cam[:, 2] + k.cy)
    # a camera mounted further out sees the same contact line lower in the image and further away
    out = OwnStemConfig(mount_offset_m=(robot_geometry.MOUNT_OUT_M + 0.02, 0.0, robot_geometry.MOUNT_UP_M))
    _, _, z2 = contact_line(k, out, heights)
    assert np.all(z2 > z)


def test_geometry_trust_follows_the_d405_stereo_noise():
    seg = GeometricSegmenter()
    c, f = seg.config, 215.0
    # the depth at which the D405's noise reaches max_depth_noise_m: full trust up to it, none at twice the noise
    z1 = math.sqrt(c.max_depth_noise_m * f * d405.BASELINE_M / d405.SUBPIXEL_SIGMA_PX)
    z2 = math.sqrt(2.0 * c.max_depth_noise_m * f * d405.BASELINE_M / d405.SUBPIXEL_SIGMA_PX)
    r = seg.geometry_reliability(np.array([0.5 * z1, 0.999 * z1, 1.001 * z2]), f)
    assert r[0] == 1.0 and r[1] == pytest.approx(1.0, abs=1e-2) and r[2] == 0.0
    # a wider stereo baseline is less noisy at the same depth, so the geometry is trusted further
    wide = GeometricSegmenter(GeometricConfig(stereo_baseline_m=2 * d405.BASELINE_M))
    assert wide.geometry_reliability(np.array([1.001 * z2]), f)[0] > 0.0


def test_scored_ids_are_the_stack_label_ids():
    index = np.array([[VOCABULARY.index("trunk"), VOCABULARY.index("leaves"), VOCABULARY.index("wall"), 255]], np.uint8)
    assert to_gt_ids(VOCABULARY, index).tolist() == [[labels.LABEL_TRAVERSABLE, labels.LABEL_OBSTACLE,
                                                      labels.LABEL_OTHER, labels.LABEL_NONE]]
    assert GT_NAMES == {k: v for k, v in labels.LABEL_NAMES.items() if k != labels.LABEL_NONE}
    assert set(CLASS_TO_GT.values()) == set(GT_NAMES)


@pytest.mark.parametrize("key, value, names", [
    ("segmenter.geometric.own_stem.min_radius_m", "0.05", "own_stem"),
    ("segmenter.geometric.stereo_baseline_m", "0", "stereo_baseline_m"),
    ("segmenter.samclip.gate", "1.5", "samclip.gate"),
    ("segmenter.backend", "nope", "segmenter.backend"),
    ("max_rate_hz", "0", "max_rate_hz"),
])
def test_a_bad_value_anywhere_is_one_config_error_naming_it(key, value, names):
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        load_config(SegmenterConfig, overrides={key: value}, env={})


def test_a_good_override_reaches_the_nested_section():
    cfg = load_config(SegmenterConfig, overrides={"segmenter.geometric.own_stem.seed_rows": "30"}, env={})
    assert cfg.segmenter.geometric.own_stem.seed_rows == 30
    assert cfg.segmenter.geometric.own_stem.mount_tilt_rad == robot_geometry.MOUNT_TILT_RAD
