"""Faults mid-mission (``app/fault_bench.py``): the robot stops while a service or the network is
gone, and the mission completes after it is back.

``services``: one mission kills mapper, slam, segmenter and planner in turn (SIGKILL, like a
crash), each after the robot made progress since the previous one came back. The mapper goes
first, as soon as the goal is active; a restarted mapper starts from its resume map, SLAM from its
resume pose, the planner from its goal. Per outage, on the bus log: no action is sent while the
service is down (after the time the planner needs to notice), robot/state says the motors stand
still, and at the end the goal is reached in the simulator's truth. ``router``: the router is
killed and started again on its port: the bridge halts on the lost link, every service
reconnects by itself, and the mission goes on to its goal. The bridge itself is not killed: in
sim mode it hosts the simulated world (docs/bridge.md, "Crash recovery").

No timing is asserted beyond generous delays; ``python -m bench.faults --runs 10`` gives the
first-attempt rates, these tests allow one retry as every live mission does.
"""

from __future__ import annotations

import pytest

from mission_attempts import first_success
from app.fault_bench import run_fault

pytestmark = pytest.mark.timeout(900)


@pytest.mark.parametrize("fault", ["services", "router"])
def test_a_fault_stops_the_robot_and_the_mission_completes_after_it(tmp_path, fault):
    run, failed = first_success(lambda i: run_fault(fault, 0, str(tmp_path / f"attempt{i}")),
                                lambda r: r.passed, lambda r: r.describe())
    assert run.passed, failed
