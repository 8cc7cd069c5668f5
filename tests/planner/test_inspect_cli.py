"""``stembot pub goal inspect``: the Goal it sends, and one clear error for bad input."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from cli.bus_cmds import goal_message
from common.errors import StembotError
from common.messages import Goal


def test_inspect_goal_with_and_without_a_region():
    whole = goal_message(["inspect"])
    assert whole.kind == "inspect" and whole.region is None and whole.coverage == 0 and whole.budget_s == 0
    boxed = goal_message(["inspect"], region="-0.2,-0.2,0.1,0.2,0.2,0.5", coverage=0.8, budget_s=300)
    assert np.allclose(boxed.region, [-0.2, -0.2, 0.1, 0.2, 0.2, 0.5])
    assert Goal.decode(boxed.encode()).coverage == 0.8
    spaced = goal_message(["inspect"], region="-0.2 -0.2 0.1 0.2 0.2 0.5")  # --region given six numbers
    assert np.allclose(spaced.region, boxed.region)


@pytest.mark.parametrize("values, kw, message", [
    (["inspect"], {"region": "0,0,0,1,1"}, "six numbers"),
    (["inspect"], {"region": "0,0,0,1,x,1"}, "six numbers"),
    (["inspect"], {"region": "0,0,0,1,-1,1"}, "min < max"),
    (["inspect"], {"coverage": 1.5}, "--coverage must be within 0..1"),
    (["inspect", "1"], {}, "takes no X Y Z"),
    (["0", "0", "1"], {"region": "0,0,0,1,1,1"}, "belong to pub goal inspect"),
    (["0", "1"], {}, "X Y Z"),
])
def test_bad_inspect_goals_are_one_clear_error(values, kw, message):
    with pytest.raises(StembotError, match=message):
        goal_message(values, **kw)


def test_point_goals_are_as_before_and_old_payloads_decode():
    g = goal_message(["-0.02", "0.01", "0.60"], goal_id="g1")
    assert g.kind == "state" and np.allclose(g.point, [-0.02, 0.01, 0.6]) and g.region is None
    assert goal_message(["0", "0.05", "0.9"], visible=True).kind == "visibility"
    old = {k: v for k, v in msgpack.unpackb(g.encode()).items() if k not in ("region", "coverage", "budget_s")}
    back = Goal.decode(msgpack.packb(old))  # a goal from a CLI that predates inspection
    assert back.kind == "state" and back.region is None and back.coverage == 0
