"""A mission on an imported plant: a lab's scan as stem and leaf meshes, a goal of its own.

The meshes are written from a preset (its stem and leaf parts, pot left out) into tmp_path, so
the test needs no data; the bridge process loads them itself (``sim.stem_mesh``,
``sim.leaf_mesh``) and the supervisor loads the same files for the goal and the evaluation."""

from __future__ import annotations

import subprocess
from pathlib import Path
import sys

import numpy as np
import pytest

from app.mission import MissionConfig, build_mission, run_mission
from sim.plant import LABEL_LEAF, LABEL_STEM


def write_meshes(tmp_path, preset: str = "dracaena"):
    import trimesh

    from sim.plants import make_plant

    plant = make_plant(preset)
    paths = []
    for label, name in ((LABEL_STEM, "stem.ply"), (LABEL_LEAF, "leaves.ply")):
        parts = [p for p in plant.parts if p.label == label]
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        mesh = trimesh.Trimesh(np.concatenate([p.vertices for p in parts]),
                               np.concatenate([p.triangles + o for p, o in zip(parts, offsets)]), process=False)
        mesh.export(str(tmp_path / name))
        paths.append(str(tmp_path / name))
    return paths


def _demo(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "cli.main", "demo", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_bad_meshes_and_far_goals_fail_before_anything_starts(tmp_path):
    from common.errors import StembotError

    stem, leaves = write_meshes(tmp_path)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nthis is not a mesh\n")
    cases = [
        (dict(stem_mesh=stem, leaf_mesh=str(garbage), goal=(0, 0, 0.2)), "garbage.ply"),
        (dict(stem_mesh=stem, leaf_mesh=leaves, goal=(0.3, 0, 0.2)), "mm from the stem surface"),
        (dict(stem_mesh=stem, leaf_mesh=leaves, visible=(3, 0, 0.2)), "m from the plant"),
        (dict(stem_mesh=stem, leaf_mesh=leaves), "needs a goal"),
        (dict(stem_mesh=stem, goal=(0, 0, 0.2)), "both a stem mesh and a leaf mesh"),
        (dict(stem_mesh=stem, leaf_mesh=leaves, goal=(0, 0, 0.2), visible=(0, 0, 0.3)), "not both"),
    ]
    for kw, words in cases:
        with pytest.raises(StembotError, match=words):
            build_mission(MissionConfig(**kw))
    # through the command line: exit 2 with the reason, and nothing was started (no logs folder)
    out = _demo("--stem-mesh", str(tmp_path / "nope.ply"), "--leaf-mesh", leaves, "--goal", "0", "0", "0.2",
                "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "mesh file not found" in out.stderr and "nope.ply" in out.stderr
    assert not (tmp_path / "o" / "logs").exists()
    out = subprocess.run([sys.executable, "-m", "cli.main", "bench", "paper", "--stem-mesh", stem, "--leaf-mesh", leaves,
                          "--goal", "0.3", "0", "0.2", "--out", str(tmp_path / "b")], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "from the stem surface" in out.stderr and out.stdout == ""
    assert not (tmp_path / "b" / "stem" / "logs").exists()


def test_a_point_goal_is_moved_onto_the_stem_surface(tmp_path):
    stem, leaves = write_meshes(tmp_path)
    plant, mission, T0 = build_mission(MissionConfig(stem_mesh=stem, leaf_mesh=leaves, goal=(0.0, 0.0, 0.2)))
    assert plant.name == "stem" and plant.skeleton is not None
    assert mission.goal_kind == "state" and mission.d_tof_m == 0.020
    axis_s, axis_d = plant.skeleton[0].closest(mission.goal)
    r = plant.skeleton[0].frame_at(axis_s)[4]
    assert axis_d == pytest.approx(r, abs=0.002)  # on the surface, not on the axis where it was given
    assert abs(mission.goal[2] - 0.2) < 0.01


@pytest.mark.timeout(600)
def test_the_mission_reaches_a_point_goal_on_an_imported_plant(tmp_path):
    from sim.importer import load_plant
    from sim.robot import RobotState, SimRobot

    stem, leaves = write_meshes(tmp_path)
    # 0.15 m straight above where the robot starts (this test is about the imported plant's
    # plumbing; yawing round a sparsely mapped stem is the paper bench's business)
    start = SimRobot(load_plant(stem, leaves), start=RobotState(0, 0.04, 0.0)).body_pose()[:3, 3]
    from mission_attempts import first_success

    result, failed = first_success(
        lambda i: run_mission(MissionConfig(stem_mesh=stem, leaf_mesh=leaves, goal=(start[0], start[1], start[2] + 0.15),
                                            timeout_s=150, out_dir=str(tmp_path / ("run" if i == 0 else f"run{i}")),
                                            quiet=True)),
        lambda r: r.reached, lambda r: r.reason)
    assert result.reached, failed
    from sim.robot import default_T_body_camera

    with result.log.lock:
        last = result.log.truth[max(result.log.truth)][1]
    body = last @ np.linalg.inv(default_T_body_camera())
    assert np.linalg.norm(body[:3, 3] - result.mission.goal) < 0.03  # in the simulator's truth
    assert result.plant is not None and result.plant.name == "stem"
    # the bridge hosted the imported plant: its logged settings name the meshes
    log = (Path(result.out_dir) / "logs" / "bridge.log").read_text()
    assert "stem.ply" in log and "leaves.ply" in log
    from app.report import write_report

    report = write_report(result)
    text = open(report).read()
    assert "Goal reached" in text and "| traversable |" in text
