"""The wire format: a msgpack map, then the out-of-band bytes of large arrays, checked strictly.

Large arrays travel after the map, referenced by ``[offset, nbytes]`` from the 8-aligned start of
the tail, and decode as zero-copy, aligned, read-only views of the payload; small ones stay
inline. Every reference is checked (in bounds, no overlap, no gap beyond alignment padding, no
byte of the tail unaccounted for), and payloads written before the tail existed still decode.
"""

from __future__ import annotations

from contextlib import contextmanager

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import codec
from common.codec import ALIGN, INLINE_MAX, packb, read_map
from common.errors import DecodeError
from common.messages import REGISTRY, Frame, Intrinsics, Labels, Pose, Trajectory, decode_any
from message_strategies import any_message, assert_same, has_jpeg


def frame(h: int = 48, w: int = 64, **kw) -> Frame:
    rng = np.random.default_rng(3)
    return Frame(seq=1, stamp_ns=2, intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2, w, h), depth_scale=1000.0,
                 depth=rng.integers(0, 5000, (h, w), dtype=np.uint16), rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), **kw)


@contextmanager
def inline_max(n: int):
    """Encode with another inline limit (1: every non-empty array out of band)."""
    old = codec.INLINE_MAX
    codec.INLINE_MAX = n
    try:
        yield
    finally:
        codec.INLINE_MAX = old


def layout(payload: bytes) -> tuple[dict, int, int]:
    """(map, where the map ends, where the tail starts)."""
    obj, end = read_map(payload, "test")
    return obj, end, -(-end // ALIGN) * ALIGN


def test_large_arrays_go_after_the_map_small_ones_stay_inline():
    f = frame()
    payload = f.encode()
    obj, end, start = layout(payload)
    assert list(obj)[:2] == ["schema", "v"] and obj["schema"] == "Frame" and obj["v"] == 1
    depth, rgb, T = obj["depth"], obj["rgb"], obj["T_body_camera"]
    assert "data" not in depth and "data" not in rgb and "at" not in T  # 128 B pose stays inline
    assert depth["at"] == [0, f.depth.nbytes]
    assert rgb["at"] == [-(-f.depth.nbytes // ALIGN) * ALIGN, f.rgb.nbytes]
    assert len(payload) == start + rgb["at"][0] + rgb["at"][1]  # the last segment ends the payload
    assert payload[end:start] == bytes(start - end)
    assert payload[start:start + f.depth.nbytes] == f.depth.tobytes()
    p = Pose(seq=1, stamp_ns=2, T_world_camera=np.eye(4)).encode()
    assert read_map(p, "test")[1] == len(p)  # small messages are one map, nothing after it


def test_decoded_arrays_are_aligned_read_only_views_of_the_payload():
    payload = frame().encode()
    back = Frame.decode(payload)
    base = np.frombuffer(payload, np.uint8)
    for arr in (back.depth, back.rgb):
        assert np.shares_memory(arr, base)  # zero copy
        assert arr.flags.aligned and not arr.flags.writeable
        assert arr.__array_interface__["data"][0] % ALIGN == 0
    for kind in (bytearray, memoryview):
        b = Frame.decode(kind(payload))
        assert not b.depth.flags.writeable and np.array_equal(b.depth, back.depth)


def test_jpeg_and_png_images_go_out_of_band_too():
    f = frame(240, 320, rgb_codec="jpeg", depth_codec="png")
    payload = f.encode()
    obj = layout(payload)[0]
    assert obj["rgb"]["codec"] == "jpeg" and "at" in obj["rgb"]
    assert obj["depth"]["codec"] == "png" and "at" in obj["depth"]
    back = Frame.decode(payload)
    assert np.array_equal(back.depth, f.depth) and back.rgb.shape == f.rgb.shape


def test_inline_payloads_of_the_old_format_still_decode():
    # recordings made before the tail existed hold every array inline: they must still decode
    f = frame()
    old = packb({**f.to_obj(), "schema": "Frame", "v": 1})
    assert read_map(old, "test")[1] == len(old)
    assert_same(f, Frame.decode(old))
    assert_same(f, decode_any(old))


@pytest.mark.parametrize("limit", [INLINE_MAX, 1])
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=any_message)
def test_round_trip_with_arrays_inline_or_out_of_band(limit, msg):
    with inline_max(limit):
        payload = msg.encode()
    back = type(msg).decode(payload)
    assert_same(msg, back)
    if not has_jpeg(msg):
        with inline_max(limit):
            assert back.encode() == payload


# -- forged references ---------------------------------------------------------------------------
def rebuild(obj: dict, tail: bytes) -> bytes:
    head = packb(obj)
    return head + bytes(-len(head) % ALIGN) + tail


def parts(payload: bytes) -> tuple[dict, bytes]:
    obj, _, start = layout(payload)
    return obj, payload[start:]


@pytest.fixture
def two_segments() -> tuple[dict, bytes]:
    return parts(frame().encode())


FORGED_REFS = [None, 5, "0", [0], [0, 1, 2], [True, 8], [0, True], [0.0, 8], [-8, 8], [0, 0], [0, -1], [0, 2**64 - 1],
               [2**63, 8], ["0", 8]]


@pytest.mark.parametrize("ref", FORGED_REFS, ids=str)
def test_forged_reference_values_are_refused(two_segments, ref):
    obj, tail = two_segments
    obj["depth"]["at"] = ref
    with pytest.raises(DecodeError, match=r"Frame\.depth"):
        Frame.decode(rebuild(obj, tail))


def test_references_must_tile_the_tail(two_segments):
    obj, tail = two_segments
    d, r = obj["depth"]["at"], obj["rgb"]["at"]
    cases = {
        "out of bounds": ("rgb", [r[0] + 8, r[1]], tail),
        "overlap": ("rgb", [d[0], r[1]], tail),
        "gap": ("rgb", [r[0] + 8, r[1]], tail + bytes(8)),
        "unaligned": ("rgb", [r[0] + 1, r[1]], tail + bytes(1)),
    }
    for what, (field, ref, t) in cases.items():
        forged = {**obj, field: {**obj[field], "at": ref}}
        with pytest.raises(DecodeError, match="Frame"):
            Frame.decode(rebuild(forged, t))
        with pytest.raises(DecodeError):
            decode_any(rebuild(forged, t))


def test_every_tail_byte_must_belong_to_a_field(two_segments):
    obj, tail = two_segments
    for extra in (b"\x00", bytes(8), b"\x01" * 9):
        with pytest.raises(DecodeError, match="belong to no field"):
            Frame.decode(rebuild(obj, tail + extra))
    no_rgb = {**obj, "rgb": None}  # the rgb bytes are still there, but nothing claims them
    with pytest.raises(DecodeError, match="belong to no field"):
        Frame.decode(rebuild(no_rgb, tail))


def test_padding_must_be_zero():
    # 47x63 uint16 depth is 5922 bytes: 6 bytes of padding before the rgb segment; the source
    # string is lengthened until the map does not end on an 8-byte boundary either
    source = next(s for s in ("", "x", "xx", "xxx") if len(packb(parts(frame(47, 63, source=s).encode())[0])) % ALIGN)
    obj, tail = parts(frame(47, 63, source=source).encode())
    head = packb(obj)
    pad = -len(head) % ALIGN
    assert pad and Frame.decode(head + bytes(pad) + tail)
    with pytest.raises(DecodeError, match="not a tail"):
        Frame.decode(head + b"\x01" * pad + tail)
    end = obj["depth"]["at"][1]
    assert end % ALIGN
    t = bytearray(tail)
    t[end] = 1
    with pytest.raises(DecodeError, match="padding"):
        Frame.decode(head + bytes(pad) + bytes(t))


def test_inline_data_and_a_reference_together_are_refused(two_segments):
    obj, tail = two_segments
    obj["depth"]["data"] = b"\x00" * 16
    with pytest.raises(DecodeError, match=r"Frame\.depth.*both"):
        Frame.decode(rebuild(obj, tail))


def test_a_reference_without_a_tail_is_refused(two_segments):
    obj, _ = two_segments
    with pytest.raises(DecodeError, match=r"Frame\.depth.*without a tail"):
        Frame.decode(packb(obj))
    with pytest.raises(DecodeError, match="without a tail"):
        Frame.from_obj(obj)


def test_a_reference_in_a_nested_message_list_uses_the_same_tail():
    # Trajectory's arrays are top level; a list of nested messages shares the payload's tail too
    with inline_max(1):
        t = Trajectory(stamp_ns=1, epoch=2, seqs=np.arange(3), poses=np.tile(np.eye(4), (3, 1, 1)))
        payload = t.encode()
    assert "at" in layout(payload)[0]["poses"]
    assert_same(t, Trajectory.decode(payload))


def test_labels_png_index_out_of_band_round_trips():
    idx = np.full((64, 64), 255, np.uint8)
    idx[10:40, 5:50] = 1
    lab = Labels(seq=1, stamp_ns=2, classes=["leaves", "trunk"], index=idx,
                 confidence=np.ones((64, 64), np.float32), index_codec="png")
    with inline_max(1):
        payload = lab.encode()
    assert "at" in layout(payload)[0]["index"]
    assert np.array_equal(Labels.decode(payload).index, idx)


# -- random damage to payloads with tails: nothing but DecodeError --------------------------------
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DECODERS = [REGISTRY[n].decode for n in sorted(REGISTRY)] + [decode_any]


def only_decode_error(decode, data) -> None:
    try:
        msg = decode(data)
    except DecodeError as exc:
        assert str(exc)
        return
    assert type(decode_any(msg.encode())) is type(msg)


@FUZZ
@given(any_message, st.data())
def test_cut_and_mutated_out_of_band_payloads(msg, data):
    with inline_max(1):
        payload = msg.encode()
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(DecodeError):
        type(msg).decode(payload[:cut])
    buf = bytearray(payload)
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(buf) - 1))
        if data.draw(st.booleans()):
            buf[i] ^= 1 << data.draw(st.integers(0, 7))
        else:
            buf[i:i] = data.draw(st.binary(min_size=1, max_size=9))
    for decode in DECODERS:
        only_decode_error(decode, bytes(buf))


def test_large_payload_map_is_found_from_a_prefix():
    # a map bigger than the first prefix read, followed by a tail
    f = frame(source="s" * 20_000)
    payload = f.encode()
    assert read_map(payload, "t")[1] > codec.SMALL
    assert_same(f, Frame.decode(payload))
    with pytest.raises(DecodeError, match="truncated|not valid"):
        Frame.decode(payload[:15_000])
    with pytest.raises(DecodeError):
        Frame.decode(msgpack.packb({"schema": "Frame"})[:-1] + bytes(10_000))
