"""The whole system as separate processes on the simulator: the mission's goal is reached, in
the simulator's truth, with every service in its own process talking over a real router."""

from __future__ import annotations

import numpy as np
import pytest

from app.mission import MissionConfig, run_mission
from mission_attempts import first_success

pytestmark = pytest.mark.timeout(600)


@pytest.mark.parametrize("plant,climb", [("dracaena", 0.15)])
def test_the_mission_reaches_its_goal(tmp_path, plant, climb):
    result, failed = first_success(
        lambda i: run_mission(MissionConfig(plant=plant, climb_m=climb, timeout_s=150,
                                            out_dir=str(tmp_path / f"attempt{i}"), quiet=True)),
        lambda r: r.reached, lambda r: r.reason)
    assert result.reached, failed
    assert result.steps > 5
    # the goal is reached in the simulator's truth, not only in the SLAM estimate
    from sim.robot import default_T_body_camera

    with result.log.lock:
        last = result.log.truth[max(result.log.truth)][1]
    body = last @ np.linalg.inv(default_T_body_camera())
    assert np.linalg.norm(body[:3, 3] - result.mission.goal) < 0.03
    assert result.snapshot is not None and len(result.snapshot.keys) > 0


def test_demo_with_an_unknown_plant_exits_2_naming_the_known_ones(tmp_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--plant", "nope", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "unknown plant 'nope'" in out.stderr and "dracaena" in out.stderr
