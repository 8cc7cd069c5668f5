"""``stembot bench paper``: the paper's table from real missions, and its building blocks.

The unit tests build a ``MissionResult`` by hand (poses off the truth by a known amount, a map
of voxels on and off the plant, a known motion pattern) and check the figures and the table
that come out. The end-to-end test runs the bench on one plant with a short climb, through the
command line, as a user would."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from app.paper_bench import PLANTS, bench_row, format_table, paper_fields
from app.mission import MissionLog, MissionResult
from app.report import MissionFigures, figures
from common.messages import MapSnapshot
from sim.missions import PAPER, PAPER_TEXT, mission_for, planner_step_voxels
from sim.plants import make_plant

CHAMFER_FIELDS = [f"chamfer_{c}_{s}_mm" for c in ("all", "traversable", "obstacle") for s in ("mean", "std", "median")]


def _synthetic_result(plant, offset_mm: float = 2.0) -> MissionResult:
    """A mission whose SLAM is 3 mm off the truth in x, whose map is the plant's surface shifted
    by ``offset_mm`` (stem voxels traversable, leaf voxels obstacle) plus one stray voxel 50 mm
    off, and whose robot moved 3 s of every 4 s."""
    mission = mission_for(plant, climb_m=0.1)
    log = MissionLog()
    for seq in range(20):
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.0, 0.05 + 0.005 * seq]
        est = T.copy()
        est[0, 3] += 0.003
        log.truth[seq] = (seq, T)
        log.poses.append((seq, seq, est, "ok", 10.0, float(seq)))
    for k in range(41):  # 10 Hz robot/state: moving on [0, 3) s of every 4 s, for 4 s
        log.robot.append((k * 0.1, (k % 40) < 30))
    res = 0.003
    pts, labels = plant.sample_surface(20_000, seed=5)
    keep = np.isin(labels, (1, 2))
    pts, labels = pts[keep], labels[keep]
    shifted = pts + np.array([0.0, 0.0, offset_mm / 1000.0])
    keys, idx = np.unique(np.floor(shifted / res).astype(np.int32), axis=0, return_index=True)
    lab = labels[idx]
    stray = np.floor((pts[0] + np.array([0.05, 0.0, 0.0])) / res).astype(np.int32)
    keys = np.vstack([keys, stray[None]])
    lab = np.append(lab, 2)
    logodds = np.full((len(keys), 2), -3.0, np.float32)
    logodds[lab == 1, 0] = 3.0
    logodds[lab == 2, 1] = 3.0
    snap = MapSnapshot(epoch=0, seq=1, stamp_ns=1, resolution=res, classes=["traversable", "obstacle"],
                       keys=keys, logodds=logodds)
    return MissionResult(True, "goal reached after 12 actions", mission, log, snap, 0.0, 4.0, 12, [], "", plant)


def test_figures_of_a_synthetic_mission_are_the_ones_put_in():
    plant = make_plant("dracaena")
    result = _synthetic_result(plant)
    f = figures(result, plant)
    assert f.reached and f.steps == 12 and f.time_to_goal_s == pytest.approx(4.0)
    assert f.ate_rmse_mm == pytest.approx(3.0, abs=1e-6)
    assert f.moving_fraction == pytest.approx(0.75, abs=0.01)
    # the map is the surface moved 2 mm up and quantised to 3 mm voxels (centres within 2.6 mm of
    # the point): every category's median distance lies in (0, 2 + 2.6] mm; the one stray voxel
    # pulls the mean above the median
    for cat in ("all", "traversable", "obstacle"):
        mean, std, med = f.chamfer[cat]
        assert 0.3 < med < 4.6, (cat, f.chamfer[cat])
    assert f.chamfer["all"][0] > f.chamfer["all"][2]
    assert f.voxels["traversable"] > 50 and f.voxels["obstacle"] > 50


def test_a_row_holds_our_figures_and_every_figure_the_paper_reports():
    plant = make_plant("ficus")
    mission = mission_for(plant)
    figs = MissionFigures(True, "goal reached", 40, 61.25, 0.5, 4.321,
                          {"all": (8.0, 4.0, 6.0), "traversable": (5.0, 2.0, 4.0), "obstacle": (9.0, 5.0, 7.0)},
                          {"traversable": 700, "obstacle": 9000})
    row = bench_row("ficus", mission, figs, step_voxels=2.5)
    assert row["reached"] is True and row["steps"] == 40 and row["time_to_goal_s"] == 61.2
    assert row["goal_kind"] == "point" and row["d_tof_mm"] == 21.0
    assert row["delta_l_voxels"] == 5.0  # the paper's Ficus step (0.2 mm) is twice the others' (0.1 mm)
    assert row["chamfer_traversable_median_mm"] == 4.0 and row["ate_rmse_mm"] == 4.32
    p = PAPER["ficus"]
    assert row["paper_chamfer_all_mean_mm"] == p.chamfer_mm["all"][0]
    assert row["paper_moving"] == round(PAPER_TEXT["moving_fraction"], 3)
    assert all(not isinstance(v, (dict, list)) or k in ("goal", "paper_goal_location") for k, v in row.items())
    table = format_table([row])
    lines = table.splitlines()
    assert lines[2].startswith("| ficus | ours | point | yes | 40 | 61.2 | 50 % | 8.00 ± 4.00 (6.00)")
    assert "| paper | point | yes | - | - | 23 % | 20.75 ± 18.27 (15.45)" in lines[3]
    assert "0.39x (mean)" in lines[4]  # 8.00 / 20.75
    assert "2.16x" in lines[4]  # moving 0.5 / 0.231


def test_the_paper_figures_agree_with_the_papers_text():
    """The per-plant bars (read off Fig. chamfer metrics) average to the text's figures."""
    art = np.mean([PAPER[p].chamfer_mm["all"][0] for p in PLANTS if PAPER[p].specimen == "artificial"])
    live = np.mean([PAPER[p].chamfer_mm["all"][0] for p in PLANTS if PAPER[p].specimen == "live"])
    live_trav = np.mean([PAPER[p].chamfer_mm["traversable"][0] for p in PLANTS if PAPER[p].specimen == "live"])
    assert art == pytest.approx(PAPER_TEXT["chamfer_artificial_mean_mm"], abs=0.1)
    assert live == pytest.approx(PAPER_TEXT["chamfer_live_mean_mm"], abs=0.1)
    assert live_trav == pytest.approx(PAPER_TEXT["chamfer_live_traversable_mean_mm"], abs=0.1)
    assert [PAPER[p].goal_spec for p in PLANTS] == ["point", "visibility", "visibility", "point"]
    assert [PAPER[p].d_tof_mm for p in PLANTS] == [21, 20, 16, 21]
    assert paper_fields("bench_16mm")["paper_goal_spec"] is None


def test_visibility_targets_start_out_of_the_cameras_range():
    from sim.missions import HIDDEN_RANGE_M
    from sim.robot import RobotState, SimRobot

    for name in ("olea", "monstera"):
        plant = make_plant(name)
        m = mission_for(plant)
        assert m.goal_kind == "visibility" and m.d_tof_m == PAPER[name].d_tof_mm / 1000
        cam = SimRobot(plant, start=RobotState(m.start_segment, m.start_s, m.start_angle)).camera_pose()[:3, 3]
        gt, _ = plant.sample_surface(20_000, seed=0)
        assert np.min(np.linalg.norm(gt - m.goal, axis=1)) < 0.06  # beside the plant
        if name == "olea":  # tall enough: beyond the D405's 0.5 m from the start
            assert np.linalg.norm(m.goal - cam) >= HIDDEN_RANGE_M - 1e-9
        assert planner_step_voxels(m, 2.5) == 2.5


@pytest.mark.timeout(600)
def test_bench_paper_on_dracaena_prints_json_rows_with_the_papers_columns(tmp_path):
    from mission_attempts import first_success

    out, failed = first_success(
        lambda i: subprocess.run([sys.executable, "-m", "cli.main", "bench", "paper", "--plants", "dracaena",
                                  "--climb", "0.15", "--timeout", "150", "--json", "--out", str(tmp_path)],
                                 capture_output=True, text=True, timeout=280),
        lambda o: o.returncode == 0, lambda o: o.stderr[-1500:])
    assert out.returncode == 0, failed
    doc = json.loads(out.stdout)
    assert len(doc["runs"]) == 1 and doc["plants"][0]["runs"] == 1
    row = doc["runs"][0]
    assert row["plant"] == "dracaena" and row["goal_kind"] == "point" and row["reached"] is True
    assert row["seed"] == 0 and row["outcome"] == "reached" and row["cause"] == "goal_reached" and row["first_attempt"]
    assert row["steps"] > 5 and row["time_to_goal_s"] > 0 and 0 < row["moving"] <= 1
    assert row["d_tof_mm"] == 21.0
    for k in CHAMFER_FIELDS:
        assert isinstance(row[k], float) and row[k] >= 0, k
        assert isinstance(row["paper_" + k], float), k
    assert row["voxels_traversable"] > 0 and row["voxels_obstacle"] > 0
    assert 0 <= row["ate_rmse_mm"] < 50
    assert row["paper_reached"] is True and row["paper_goal_spec"] == "point" and row["paper_d_tof_mm"] == 21.0
    assert "[bench paper" in out.stderr and "run 1/1: dracaena seed 0: reached" in out.stderr  # progress, on stderr
    assert "[mission" in out.stderr
    run_dir = tmp_path / "dracaena" / "seed0"
    assert (run_dir / "report.md").is_file() and (run_dir / "chamfer.png").is_file()
    assert json.loads((tmp_path / "paper.json").read_text())["runs"][0]["plant"] == "dracaena"
    assert "| dracaena | ours | point | yes |" in (tmp_path / "paper.md").read_text()


def test_the_report_of_a_synthetic_mission_has_its_figures_and_pictures(tmp_path):
    plant = make_plant("dracaena")
    result = _synthetic_result(plant)
    result.out_dir = str(tmp_path)
    from app.report import write_report

    text = open(write_report(result)).read()
    assert "**Goal reached**" in text and "ATE (RMSE against the simulator's truth): raw 3.00 mm" in text
    # the synthetic SLAM error is one offset of the whole frame: aligning removes it, from the map too
    assert "after aligning the trajectory to the truth 0.00 mm" in text
    assert "| aligned mean mm |" in text
    assert "robot moving 75%" in text and "| traversable |" in text and "a quarter turn round" in text
    for png in ("trajectory.png", "map.png", "chamfer.png"):
        assert (tmp_path / png).stat().st_size > 10_000, png
