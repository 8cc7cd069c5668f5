"""Every message type round-trips through its bytes, with raw, JPEG and PNG images."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.codec import read_map, unpackb
from common.errors import DecodeError, EncodeError
from common.keys import TOPICS
from common.messages import REGISTRY, Frame, Intrinsics, Labels, Pose, decode_any
from message_strategies import assert_same, forge, has_jpeg, messages, smooth_rgb

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAMES = sorted(REGISTRY)


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(data=st.data())
def test_round_trip(name, data):
    cls = REGISTRY[name]
    msg = data.draw(messages(cls))
    payload = msg.encode()
    obj = read_map(payload, name)[0]
    assert obj["schema"] == name and obj["v"] == cls.VERSION
    back = cls.decode(payload)
    assert_same(msg, back, name)
    assert_same(msg, decode_any(payload), name)
    if not has_jpeg(msg):
        assert back.encode() == payload  # decoding loses nothing: re-encoding gives the same bytes


def test_every_topic_names_a_registered_schema():
    for topic, t in TOPICS.items():
        assert t.schema in REGISTRY, f"topic {topic} names {t.schema}, which is not a message type"


def test_every_registered_type_declares_a_decodable_strategy():
    # a draw per type, so a new type whose fields the generic strategy cannot build fails here
    for name in NAMES:
        @settings(max_examples=3, deadline=None, database=None)
        @given(messages(REGISTRY[name]))
        def check(msg):
            assert type(REGISTRY[name].decode(msg.encode())) is REGISTRY[name]
        check()


def _frame(rgb_codec: str, depth_codec: str, h: int = 480, w: int = 640) -> Frame:
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (2000 + 3 * xx + 2 * yy).astype(np.uint16)
    depth[rng.random((h, w)) < 0.05] = 0  # holes, as a D405 has
    base = rng.integers(0, 256, 3).astype(np.uint8)
    rgb = smooth_rgb(h, w, base, rng.integers(-16, 17, (2, 2, 3)).astype(np.int8))
    return Frame(seq=7, stamp_ns=123, intrinsics=Intrinsics(600.0, 600.0, w / 2, h / 2, w, h), depth_scale=10000.0,
                 depth=depth, rgb=rgb, rgb_codec=rgb_codec, depth_codec=depth_codec, source="test")


def test_png_depth_is_lossless_and_smaller():
    raw, png = _frame("raw", "raw"), _frame("raw", "png")
    back = Frame.decode(png.encode())
    assert back.depth.dtype == np.uint16 and np.array_equal(back.depth, raw.depth)
    assert len(png.encode()) < len(raw.encode())


def test_jpeg_rgb_is_close_and_much_smaller():
    raw, jpg = _frame("raw", "raw"), _frame("jpeg", "png")
    back = Frame.decode(jpg.encode())
    assert back.rgb.shape == (480, 640, 3) and back.rgb.dtype == np.uint8
    assert np.abs(back.rgb.astype(int) - raw.rgb.astype(int)).mean() < 2.0
    assert np.array_equal(back.depth, raw.depth)
    assert len(jpg.encode()) * 5 < len(raw.encode())


def test_rgb_channel_order_survives_compression():
    # a pure red image must come back red (OpenCV works in BGR; the codec must swap both ways)
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0] = 200
    for codec in ("jpeg", "png"):
        f = Frame(seq=0, stamp_ns=0, intrinsics=Intrinsics(1.0, 1.0, 8, 8, 16, 16), depth_scale=1000.0,
                  depth=np.zeros((16, 16), np.uint16), rgb=rgb, rgb_codec=codec)
        back = Frame.decode(f.encode()).rgb
        assert back[..., 0].mean() > 190 and back[..., 1:].mean() < 10, codec


def test_labels_png_index_is_lossless():
    idx = np.full((30, 40), 255, np.uint8)
    idx[5:20, 10:30] = 1
    idx[0, 0] = 0
    lab = Labels(seq=1, stamp_ns=2, classes=["leaves", "trunk"], index=idx,
                 confidence=np.linspace(0, 1, 1200, dtype=np.float32).reshape(30, 40), index_codec="png")
    back = Labels.decode(lab.encode())
    assert np.array_equal(back.index, idx) and np.array_equal(back.confidence, lab.confidence)


def test_decode_names_the_message_and_field():
    p = Pose(seq=1, stamp_ns=2, T_world_camera=np.eye(4))
    obj = unpackb(p.encode(), "Pose")
    obj["T_world_camera"]["shape"] = [3, 3]
    obj["T_world_camera"]["data"] = obj["T_world_camera"]["data"][: 9 * 8]
    from common.codec import packb

    with pytest.raises(DecodeError, match=r"Pose\.T_world_camera"):
        Pose.decode(packb(obj))
    with pytest.raises(DecodeError, match=r"schema"):
        Frame.decode(p.encode())


def test_non_finite_pose_is_refused():
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(EncodeError, match="T_world_camera.*NaN"):  # the sender refuses it ...
        Pose(seq=1, stamp_ns=2, T_world_camera=T).encode()
    payload = forge(Pose(seq=1, stamp_ns=2, T_world_camera=np.eye(4)), T_world_camera=T)
    with pytest.raises(DecodeError, match="T_world_camera.*NaN"):  # ... and so does the receiver
        Pose.decode(payload)
