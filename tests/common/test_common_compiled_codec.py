"""The compiled per-class fast paths (``common/compiled_codec.py``) against the generic plan.

The fast paths must write the generic payload byte for byte, decode to the same message, and
hand every value they do not take as it is back to the generic path, so that a bad message gets
the same one error as before."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.codec import Tail, packb, read_map, unpack_payload
from common.compiled_codec import rigid_ok16
from common.errors import DecodeError, EncodeError
from common.messages import (REGISTRY, RIGID_TOL, Frame, Intrinsics, Message, Pose, TofReading, _plan,
                             rigid_error16)
from tests.common.message_strategies import any_message, assert_same, forge


def generic_encode(msg: Message) -> bytes:
    """The payload as the generic plan writes it (``to_obj``)."""
    tail = Tail()
    obj = {"schema": msg.SCHEMA, "v": msg.VERSION}
    obj.update(msg.to_obj(tail))
    return tail.join(packb(obj))


def generic_decode(cls: type[Message], data: bytes) -> Message:
    obj, tail = unpack_payload(data, cls.SCHEMA)
    msg = cls.from_obj(obj, cls.SCHEMA, tail)
    if tail is not None:
        tail.finish(cls.SCHEMA)
    return msg


def pose(T: np.ndarray | None = None, **kw) -> Pose:
    if T is None:
        T = np.eye(4)
        T[:3, 3] = (0.01, 0.02, 0.3)
    return Pose(**{"seq": 3, "stamp_ns": 10, "T_world_camera": T, "inliers": 5, "residual": 0.001,
                   "latency_ms": 2.0, **kw})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(any_message)
def test_fast_paths_write_and_read_what_the_generic_plan_does(msg: Message) -> None:
    data = msg.encode()
    assert data == generic_encode(msg)
    assert_same(type(msg).decode(data), generic_decode(type(msg), data), type(msg).__name__)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_message_class_has_fast_paths(name: str) -> None:
    plan = _plan(REGISTRY[name])
    assert plan.fast_enc is not None and plan.fast_dec is not None


def test_a_pose_takes_the_fast_paths() -> None:
    msg = pose()
    plan = _plan(Pose)
    obj = plan.fast_enc(msg, Tail(), plan.head)
    assert obj is not None and list(obj)[:2] == ["schema", "v"]
    decoded, _ = unpack_payload(msg.encode(), "Pose")
    back = plan.fast_dec(decoded, None)
    assert isinstance(back, Pose) and back.T_world_camera.tobytes() == msg.T_world_camera.tobytes()
    assert not back.T_world_camera.flags.writeable  # a view of the payload


def test_a_frame_takes_the_fast_paths_with_its_tail() -> None:
    h, w = 48, 64
    rng = np.random.default_rng(1)
    frame = Frame(seq=1, stamp_ns=2, intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2, w, h), depth_scale=1000.0,
                  depth=rng.integers(0, 5000, (h, w), dtype=np.uint16), rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    plan = _plan(Frame)
    assert plan.fast_enc(frame, Tail(), plan.head) is not None
    data = frame.encode()
    assert data == generic_encode(frame)
    obj, tail = unpack_payload(data, "Frame")
    back = plan.fast_dec(obj, tail)
    assert back is not None
    tail.finish("Frame")
    assert_same(back, frame)


@pytest.mark.parametrize("change, match", [
    ({"T": np.diag([1.0, 1.0, 1.01, 1.0])}, r"Pose\.T_world_camera: not a rigid transform"),
    ({"T": np.full((4, 4), np.nan)}, r"Pose\.T_world_camera: contains NaN"),
    ({"state": "asleep"}, r"Pose\.state: 'asleep' is not one of"),
    ({"seq": -1}, r"Pose\.seq: -1 is outside"),
    ({"residual": math.inf}, r"Pose\.residual: must be finite"),
    ({"inliers": True}, r"Pose\.inliers: expected int, got bool"),
])
def test_a_bad_pose_falls_back_to_the_generic_error(change: dict, match: str) -> None:
    msg = pose(change.pop("T", None), **change)
    plan = _plan(Pose)
    assert plan.fast_enc(msg, Tail(), plan.head) is None
    with pytest.raises(EncodeError, match=match):
        msg.encode()


def test_values_the_fast_path_does_not_know_go_the_generic_way() -> None:
    # an int in a float field, a numpy scalar, a list for a pose: generic payloads, decoded alike
    for msg in (pose(residual=1), pose(latency_ms=np.float64(3.0)),
                pose(T=np.eye(4).tolist()), TofReading(stamp_ns=1, distance_m=0)):
        plan = _plan(type(msg))
        assert plan.fast_enc(msg, Tail(), plan.head) is None
        data = msg.encode()
        assert data == generic_encode(msg)
        assert_same(type(msg).decode(data), generic_decode(type(msg), data))


@pytest.mark.parametrize("fields, match", [
    ({"T_world_camera": np.diag([1.0, -1.0, 1.0, 1.0])}, r"Pose\.T_world_camera: not a rigid transform"),
    ({"state": 3}, r"Pose\.state: expected a string"),
    ({"seq": 2**63}, r"Pose\.seq"),
    ({"residual": "x"}, r"Pose\.residual: expected a number"),
])
def test_a_forged_pose_gets_the_generic_decode_error(fields: dict, match: str) -> None:
    data = forge(pose(), **fields)
    obj, _ = unpack_payload(data, "Pose")
    assert _plan(Pose).fast_dec(obj, None) is None
    with pytest.raises(DecodeError, match=match):
        Pose.decode(data)


def test_a_missing_field_with_a_default_decodes_as_before() -> None:
    obj, _ = unpack_payload(pose().encode(), "Pose")
    del obj["epoch"]
    assert _plan(Pose).fast_dec(obj, None) is None  # the generic path fills the default
    assert Pose.from_obj(obj).epoch == 0


def test_a_fast_decode_that_gives_up_after_the_tail_leaves_no_claims() -> None:
    """The fast path claims the arrays' tail segments, then meets a form only the generic path
    takes (an extra key in ``T_body_camera``'s map, after the arrays): the generic path must see
    the tail afresh, not as claimed twice."""
    h, w = 48, 64
    frame = Frame(seq=1, stamp_ns=2, intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2, w, h), depth_scale=1000.0,
                  depth=np.ones((h, w), np.uint16), rgb=np.ones((h, w, 3), np.uint8))
    data = frame.encode()
    obj, end = read_map(data, "Frame")
    obj["T_body_camera"]["note"] = "x"
    head = packb(obj)
    payload = head + bytes(-len(head) % 8) + data[end + (-end % 8):]
    obj2, tail = unpack_payload(payload, "Frame")
    assert _plan(Frame).fast_dec(obj2, tail) is None
    assert_same(Frame.decode(payload), frame)


finite = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(finite, min_size=16, max_size=16), st.floats(0.0, 2e-3), st.integers(0, 15))
def test_rigid_ok16_agrees_with_rigid_error16(vals: list[float], eps: float, at: int) -> None:
    # random matrices are rarely rigid: also a rotation nudged by ``eps`` at one entry (near the tolerance)
    q = np.linalg.qr(np.array(vals[:9]).reshape(3, 3))[0]
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = vals[9:12]
    near = T.ravel().tolist()
    near[at] += eps
    for v in (vals, near):
        assert rigid_ok16(tuple(v), RIGID_TOL) == (rigid_error16(v) == "")
