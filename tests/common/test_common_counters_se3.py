"""The shared counters type and the rotation helpers of common/se3.py."""

import numpy as np
import pytest

from common.counters import Counters
from common.se3 import (any_perpendicular, axis_angle, matrix_to_quaternion, quaternion_to_matrix, rot_y,
                        rotation_between, slerp_rotation)
from services.bridge.core import CoreStats
from services.bridge.protocol import FrameParser, Heartbeat, encode


class _Counts(Counters):
    NAMES = ("sent", "errors")


def test_counts_start_at_zero_and_errors_keep_their_text():
    c = _Counts()
    assert c.as_dict() == {"sent": 0, "errors": 0, "last_error": ""}
    c.sent += 2
    c.error("errors", ValueError("bad frame"))
    c.error("errors", "gone")
    assert c.as_dict() == {"sent": 2, "errors": 2, "last_error": "gone"}
    same = _Counts(sent=2, errors=2)
    assert c != same
    same.last_error = "gone"
    assert c == same
    assert "sent=2" in repr(c)
    with pytest.raises(TypeError):
        _Counts(received=1)


def test_service_stats_read_the_counters():
    stats = CoreStats(accepted=1)
    stats.faults["STALL"] = 2
    assert stats.as_dict()["accepted"] == 1 and stats.as_dict()["faults"] == {"STALL": 2}
    parser = FrameParser()
    frame = encode(Heartbeat(7), 3)
    parser.feed(frame + frame[:-3] + b"\x01\x00")  # one good frame, one broken
    assert (parser.stats.frames, parser.stats.bad_frames) == (1, 1)
    assert parser.stats.as_dict()["last_error"]


def _is_rotation(R: np.ndarray) -> bool:
    return np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize("b", [[0, 0, 1], [0, 1, 0], [1, 1, 1], [-1, 0, 0], [1e-9, 0, -1]])
def test_rotation_between_takes_one_direction_onto_another(b):
    a = np.array([1.0, 0.0, 0.0]) if b[0] >= 0 else np.array([0.0, 0.0, 1.0])
    b = np.asarray(b, float) / np.linalg.norm(b)
    R = rotation_between(a, b)
    assert _is_rotation(R) and np.allclose(R @ a, b)
    assert np.allclose(rotation_between(a, -a) @ a, -a)  # antiparallel: a half turn about a normal


def test_axis_angle_rot_y_and_quaternions_agree():
    assert np.allclose(axis_angle(np.array([0.0, 2.0, 0.0]), 0.3), rot_y(0.3))
    R = axis_angle(np.array([1.0, 2.0, 3.0]), 2.5)
    assert _is_rotation(R) and np.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R)
    t = np.array([0.0, 0.0, 1.0])
    assert np.isclose(np.dot(any_perpendicular(t), t), 0.0) and np.isclose(np.linalg.norm(any_perpendicular(t)), 1.0)


def test_slerp_goes_along_the_geodesic():
    R0, R1 = rot_y(0.2), rot_y(1.4)
    assert np.allclose(slerp_rotation(R0, R1, 0.0), R0) and np.allclose(slerp_rotation(R0, R1, 1.0), R1)
    assert np.allclose(slerp_rotation(R0, R1, 0.25), rot_y(0.5))
    half = slerp_rotation(np.eye(3), axis_angle(np.array([0.0, 0.0, 1.0]), np.pi), 0.5)  # 180 degrees
    assert _is_rotation(half) and np.isclose(np.trace(half), 1.0)  # a quarter turn
