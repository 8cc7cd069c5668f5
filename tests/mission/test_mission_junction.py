"""The mission on the traversal bench's 90-degree junction (bare 16 mm PLA stem, one branch).

The bare stem is degenerate for depth-only SLAM (a cylinder constrains neither the slide along
its axis nor the turn about it); SLAM carries those directions with the commanded motion from
robot/state (``services/slam/odometry.py``), never with the simulator's truth. The goal is
``sim.missions.mission_for``'s plain climb (``climb_m=0.20``): a point on the main stem 6 cm below
the junction, a quarter turn round from the start (the branch is in view for most of the climb);
the traversal bench's own mission on this preset, onto the branch, is ``stembot bench paper``'s.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.mission import MissionConfig, run_mission
from mission_attempts import first_success

pytestmark = pytest.mark.timeout(600)


def test_the_mission_reaches_its_goal_on_the_junction_bench(tmp_path):
    result, failed = first_success(
        lambda i: run_mission(MissionConfig(plant="bench_junction90", climb_m=0.20, timeout_s=150,
                                            out_dir=str(tmp_path / f"attempt{i}"), quiet=True)),
        lambda r: r.reached, lambda r: r.reason)
    assert result.reached, failed
    from sim.robot import default_T_body_camera

    with result.log.lock:
        last = result.log.truth[max(result.log.truth)][1]
        states = [p[3] for p in result.log.poses]
    body = last @ np.linalg.inv(default_T_body_camera())
    assert np.linalg.norm(body[:3, 3] - result.mission.goal) < 0.03
    # tracked, not lost, for nearly all of the climb: the prior carries the degenerate views
    assert states.count("lost") < 0.1 * len(states), states.count("lost")
