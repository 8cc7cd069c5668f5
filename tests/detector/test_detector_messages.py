"""The detector contract's messages: Detections and Pests round-trip and refuse bad values, at
the sender (EncodeError / ValueError) and at the receiver (DecodeError)."""

from __future__ import annotations

import numpy as np
import pytest

from common.codec import packb, unpackb
from common.errors import DecodeError
from common.keys import TOPICS
from common.messages import PEST_CLASSES, Detection, Detections, Intrinsics, PestEstimate, Pests

K = Intrinsics(215.0, 215.0, 212.0, 120.0, 424, 240)


def _dets() -> Detections:
    return Detections(seq=12, stamp_ns=1_700_000_000_000_000_000, intrinsics=K, classes=list(PEST_CLASSES),
                      detections=[Detection("aphid", np.array([10.0, 20.0, 18.0, 26.0]), 0.9, 0.12, 0.004),
                                  Detection("caterpillar", np.array([100.0, 50.0, 160.0, 70.0]), 0.75, 0.2, 0.04)],
                      backend="blob")


def _pests() -> Pests:
    return Pests(stamp_ns=5, frame_seq=12, pests=[
        PestEstimate(id=0, label="beetle", position=np.array([0.1, -0.02, 0.5]), confidence=0.95, sigma_m=0.004,
                     size_m=0.006, views=3, first_seq=4, last_seq=12)], epoch=1)


def _forge(msg, **fields) -> bytes:
    obj = unpackb(packb({"schema": msg.SCHEMA, "v": msg.VERSION, **msg.to_obj()}), "forge")
    obj.update(fields)
    return packb(obj)


def test_the_topics_carry_these_messages():
    assert TOPICS["semantics/detections"].schema == "Detections" and TOPICS["semantics/detections"].qos == "stream"
    assert TOPICS["semantics/pests"].schema == "Pests" and TOPICS["semantics/pests"].qos == "state"


def test_detections_and_pests_round_trip():
    d = _dets()
    back = Detections.decode(d.encode())
    assert back.seq == 12 and back.stamp_ns == d.stamp_ns and back.intrinsics == K and back.backend == "blob"
    assert [x.label for x in back.detections] == ["aphid", "caterpillar"]
    assert np.array_equal(back.detections[1].box, [100.0, 50.0, 160.0, 70.0])
    assert back.detections[0].confidence == 0.9 and back.detections[0].depth_m == pytest.approx(0.12)
    assert back.encode() == d.encode()
    p = Pests.decode(_pests().encode())
    assert p.classes == list(PEST_CLASSES) and p.epoch == 1
    e = p.pests[0]
    assert e.label == "beetle" and e.views == 3 and np.allclose(e.position, [0.1, -0.02, 0.5])


@pytest.mark.parametrize("make", [
    lambda: Detection("aphid", np.array([10.0, 20.0, 5.0, 26.0]), 0.9),  # x1 < x0
    lambda: Detection("aphid", np.array([10.0, 20.0, 18.0, 26.0]), 1.5),  # confidence > 1
    lambda: Detection("aphid", np.array([10.0, np.nan, 18.0, 26.0]), 0.5),
    lambda: Detection("aphid", np.array([10.0, 20.0, 18.0, 26.0]), 0.5, depth_m=-0.1),
    lambda: Detections(seq=1, stamp_ns=1, intrinsics=K, classes=["aphid"],
                       detections=[Detection("mite", np.array([1.0, 1.0, 2.0, 2.0]), 0.5)]),  # not a class
    lambda: Detections(seq=1, stamp_ns=1, intrinsics=K, classes=["aphid"],
                       detections=[Detection("aphid", np.array([400.0, 1.0, 430.0, 2.0]), 0.5)]),  # off image
    lambda: PestEstimate(id=0, label="aphid", position=np.array([0.0, np.inf, 0.0]), confidence=0.5),
    lambda: Pests(stamp_ns=1, classes=["aphid"], pests=[PestEstimate(id=0, label="beetle", position=np.zeros(3),
                                                                     confidence=0.5)]),  # not a class
])
def test_a_sender_cannot_build_or_encode_bad_values(make):
    with pytest.raises(ValueError):
        make().encode()


def test_a_receiver_refuses_forged_bad_values():
    d = _dets()
    good = d.to_obj()["detections"]
    bad_label = [dict(good[0], label="mite")]
    with pytest.raises(DecodeError, match="Detections"):
        Detections.decode(_forge(d, detections=bad_label))
    bad_conf = [dict(good[0], confidence=2.0)]
    with pytest.raises(DecodeError):
        Detections.decode(_forge(d, detections=bad_conf))
    off = [dict(good[1], box={"dtype": "<f8", "shape": [4], "data": np.array([100.0, 50.0, 500.0, 70.0]).tobytes()})]
    with pytest.raises(DecodeError):
        Detections.decode(_forge(d, detections=off))
    p = _pests()
    est = p.to_obj()["pests"]
    nan = [dict(est[0], position={"dtype": "<f8", "shape": [3], "data": np.array([0.0, np.nan, 0.0]).tobytes()})]
    with pytest.raises(DecodeError):
        Pests.decode(_forge(p, pests=nan))
    with pytest.raises(DecodeError):
        Pests.decode(_forge(p, frame_seq=-3))
    with pytest.raises(DecodeError, match="classes"):
        Pests.decode(_forge(p, classes=["aphid"]))  # its beetle is no longer a class
