"""The serial codec: round trips, golden frames shared with the C++ twin, and parser fuzzing."""

from __future__ import annotations

import struct
from dataclasses import fields

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.bridge import protocol as P


def _field_strategy(code: str):
    return {
        "B": st.integers(0, 0xFF), "H": st.integers(0, 0xFFFF), "I": st.integers(0, 0xFFFFFFFF),
        "h": st.integers(-0x8000, 0x7FFF),
        "f": st.floats(width=32, allow_nan=False, allow_infinity=False),
    }[code]


def message_strategy():
    strategies = []
    for cls in P.MESSAGES.values():
        codes = cls.FORMAT[1:]
        strategies.append(st.tuples(*[_field_strategy(c) for c in codes]).map(lambda args, cls=cls: cls(*args)))
    return st.one_of(*strategies)


def test_crc_check_value():
    assert P.crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value


def test_golden_frames():
    # The same bytes are asserted by firmware/tests/test_main.cpp (test_crc_and_golden).
    assert P.encode(P.ActionCmd(7, P.Primitive.UP, 500, 300), 3).hex() == "00050303090701010801f4012c014ef600"
    assert P.encode(P.Stop(), 0).hex() == "00020401035c1000"


def test_body_sizes_match_firmware():
    # firmware/src/protocol.cpp body_size(); a mismatch would make the Nano ack BAD_ARG.
    expected = {0x01: 5, 0x02: 4, 0x03: 9, 0x04: 0, 0x05: 1, 0x06: 17, 0x07: 4,
                0x81: 12, 0x82: 7, 0x83: 8, 0x84: 7, 0x85: 32, 0x86: 7}
    assert {t: struct.calcsize(c.FORMAT) for t, c in P.MESSAGES.items()} == expected


@given(msg=message_strategy(), seq=st.integers(0, 255))
def test_round_trip(msg, seq):
    frame = P.encode(msg, seq)
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    assert len(frame) <= P.MAX_FRAME + 2
    packets = P.FrameParser().feed(frame)
    assert len(packets) == 1
    assert packets[0].seq == seq
    got = packets[0].msg
    assert type(got) is type(msg)
    for f in fields(msg):
        a, b = getattr(msg, f.name), getattr(got, f.name)
        assert a == pytest.approx(b, rel=1e-6, abs=0) if isinstance(a, float) else a == b


@given(st.binary(max_size=600))
def test_cobs_round_trip(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_random_bytes_never_crash_and_stay_bounded(data):
    parser = P.FrameParser()
    for i in range(0, len(data), 37):
        parser.feed(data[i:i + 37])
        assert len(parser._buf) <= P.MAX_FRAME
    # Whatever came before, the parser finds the next good frame.
    packets = parser.feed(P.encode(P.Heartbeat(42), 9))
    assert [p.msg for p in packets][-1:] == [P.Heartbeat(42)]


@settings(max_examples=200)
@given(msgs=st.lists(message_strategy(), min_size=1, max_size=8),
       garbage=st.lists(st.binary(max_size=80), min_size=9, max_size=9),
       chunk=st.integers(1, 64))
def test_valid_frames_found_inside_garbage(msgs, garbage, chunk):
    stream = bytearray(garbage[0])
    for i, m in enumerate(msgs):
        stream += P.encode(m, i) + garbage[i + 1]
    parser = P.FrameParser()
    found = []
    for i in range(0, len(stream), chunk):
        found += parser.feed(bytes(stream[i:i + chunk]))
    wanted = [(i, type(m), P.encode(m, i)) for i, m in enumerate(msgs)]
    got = [(p.seq, type(p.msg), P.encode(p.msg, p.seq)) for p in found]
    # Every sent frame is found in order (garbage could in theory form an extra valid frame,
    # so we check for a subsequence rather than equality).
    it = iter(got)
    assert all(any(g == w for g in it) for w in wanted)


@settings(max_examples=200)
@given(msgs=st.lists(message_strategy(), min_size=3, max_size=6), data=st.data())
def test_lost_and_duplicated_bytes_cost_one_frame(msgs, data):
    frames = [P.encode(m, i) for i, m in enumerate(msgs)]
    victim = data.draw(st.integers(0, len(frames) - 1))
    f = bytearray(frames[victim])
    pos = data.draw(st.integers(1, len(f) - 2))  # inside the COBS block
    if data.draw(st.booleans()):
        del f[pos]
    else:
        f.insert(pos, f[pos])
    frames[victim] = bytes(f)
    found = P.FrameParser().feed(b"".join(frames))
    seqs = [p.seq for p in found]
    assert victim not in seqs or found[seqs.index(victim)].msg == msgs[victim]
    assert [s for s in seqs if s != victim] == [i for i in range(len(msgs)) if i != victim]


def test_unknown_type_and_bad_body_are_rejected_and_counted():
    parser = P.FrameParser()
    stream = P.encode_packet(0x3E, 1, b"\x01\x02") + P.encode_packet(P.Hello.TYPE, 2, b"\x01") + P.encode(P.Stop(), 3)
    packets = parser.feed(stream)
    assert [p.msg for p in packets] == [P.Stop()]
    assert parser.stats.unknown_types == 1 and parser.stats.bad_bodies == 1
    raw = P.FrameParser().feed_raw(stream)
    assert [r.type for r in raw] == [0x3E, P.Hello.TYPE, P.Stop.TYPE]
    with pytest.raises(P.UnknownType):
        P.decode_message(raw[0])


def test_overlong_run_without_delimiter_is_dropped():
    parser = P.FrameParser()
    assert parser.feed(b"\x55" * 5000) == []
    assert parser.stats.overflows >= 1
    assert parser.feed(P.encode(P.Stop(), 1))[0].msg == P.Stop()


def test_encode_refuses_non_finite_and_oversize():
    with pytest.raises(ValueError):
        P.encode(P.SetParams(float("nan"), 0.1, 5, 20, 1), 0)
    with pytest.raises(ValueError):
        P.encode_packet(0x01, 0, bytes(P.MAX_BODY + 1))
    with pytest.raises(P.ProtocolError):
        P.decode_packet(b"\x05\x01\x02")
