"""The inspection mission (issue 25 point 4): its settings, the baseline's routine, the bench's
target rule, pests on the bridge's simulated plant, and one short live inspection that finds a
pest and writes its report with every section."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from app.inspect_baseline import BaselineConfig, routine
from app.inspect_bench import RunRow, baseline_window_s, target_rows
from app.inspect_figures import CurvePoint, InspectionFigures
from app.inspect_mission import InspectMissionConfig, inspection_settings, run_inspection, truth_plant
from app.mission import MissionConfig, build_mission
from common.errors import ConfigError, StembotError
from common.messages import PlannerCause
from mission_attempts import first_success

pytestmark = pytest.mark.timeout(900)


def test_the_inspections_settings_add_the_detector_and_the_same_pests_on_the_bridge(tmp_path):
    cfg = InspectMissionConfig(mission=MissionConfig(plant="dracaena", seed=3, out_dir=str(tmp_path)), pests=1.5)
    plant, mission, T0 = build_mission(cfg.mission)
    s = inspection_settings(cfg, mission, T0)
    assert set(s) == {"slam", "segmenter", "mapper", "planner", "bridge", "detector"}
    bridge = s["bridge"].check()
    assert bridge.sim.pests == 1.5 and bridge.sim.pest_seed == 3 and bridge.sim.seed == 3
    assert s["detector"].check().max_rate_hz == cfg.detector_rate_hz
    # the supervisor's truth is the bridge's draw: same density, same seed
    truth = truth_plant(cfg, plant)
    assert len(truth.pests) > 0 and truth.pests.config.seed == 3 and truth.pests.config.density == 1.5
    bad = InspectMissionConfig(mission=MissionConfig(plant="dracaena", out_dir=str(tmp_path),
                                                     settings={"detector": {"max_rate_hz": -1.0}}))
    with pytest.raises(ConfigError, match="detector"):
        inspection_settings(bad, mission, T0)


def test_a_bad_inspection_is_refused_before_anything_starts():
    with pytest.raises(StembotError, match="strategy"):
        InspectMissionConfig(strategy="wander")
    with pytest.raises(StembotError, match="six numbers"):
        InspectMissionConfig(region=(0.0, 0.0, 0.0))
    with pytest.raises(StembotError, match="budget"):
        InspectMissionConfig(budget_s=0.0)


def test_the_baseline_climbs_its_interval_then_turns_one_full_circle_round_the_stem():
    cfg = BaselineConfig(climb_step_m=0.006, turn_every_m=0.03, turn_step_rad=math.pi / 3)
    steps = list(itertools.islice(routine(cfg), 22))
    assert steps[:5] == [("UP", 0.006)] * 5
    turns = steps[5:11]
    assert {p for p, _ in turns} == {"LEFT"} and sum(m for _, m in turns) == pytest.approx(2 * math.pi)
    assert steps[11:16] == [("UP", 0.006)] * 5 and steps[16][0] == "LEFT"  # and again
    # a step that does not divide the circle is made smaller, never larger
    odd = list(itertools.islice(routine(BaselineConfig(turn_step_rad=1.0)), 12))[5:12]
    assert len(odd) == 7 and all(m <= 1.0 for _, m in odd) and sum(m for _, m in odd) == pytest.approx(2 * math.pi)
    with pytest.raises(StembotError):
        BaselineConfig(turn_every_m=0.001)


def _figs(curve: list[tuple[float, float]], precision: float = 1.0) -> InspectionFigures:
    pts = [CurvePoint(t, r, r, precision, 1) for t, r in curve]
    return InspectionFigures([1, 2], [1, 2], set(), [], [], curve[-1][1], curve[-1][1], precision, pts)


def test_the_target_compares_the_planner_within_the_time_the_baseline_stays_at_or_below_60_percent():
    base = _figs([(10.0, 0.2), (50.0, 0.6), (80.0, 0.8)])
    assert baseline_window_s(base, 120.0) == 80.0           # first passes 60 % at 80 s
    assert baseline_window_s(_figs([(10.0, 0.5)]), 120.0) == 120.0  # never: its whole run
    rows = [RunRow("tomato", 0, "baseline", "budget_exhausted", 120.0, 100, base),
            RunRow("tomato", 0, "planner", "budget_exhausted", 120.0, 90, _figs([(30.0, 0.5), (70.0, 0.9)])),
            RunRow("olea", 0, "baseline", "budget_exhausted", 120.0, 100, base),
            RunRow("olea", 0, "planner", "no_goal_state", 40.0, 30, _figs([(30.0, 0.95)], precision=0.8))]
    t = {r["plant"]: r for r in target_rows(rows)}
    assert t["tomato"]["planner_recall_under_in_window"] == 0.9 and t["tomato"]["target_met"]
    assert t["olea"]["planner_recall_under_in_window"] == 0.95 and not t["olea"]["target_met"]  # precision 0.8


def test_the_bridges_simulated_camera_sees_the_pests_of_its_setting():
    from services.bridge.config import SimConfig
    from services.bridge.simhost import SimWorld
    from sim.materials import MATERIAL_ID
    from sim.pests import PEST_MATERIALS

    pest_ids = [MATERIAL_ID[m] for m in PEST_MATERIALS]
    world = SimWorld(SimConfig(plant="dracaena", pests=2.0, pest_seed=4))
    assert len(world.plant.pests) > 0 and world.plant.pests.config.seed == 4
    assert np.isin(world.camera_scene.tri_material, pest_ids).any()
    # the robot climbs the plant itself; without the setting nothing is added
    assert getattr(world.robot.plant, "pests", None) is None
    plain = SimWorld(SimConfig(plant="dracaena"))
    assert not np.isin(plain.camera_scene.tri_material, pest_ids).any()
    with pytest.raises(ConfigError, match="sim.pests"):
        from common.config import load_config
        from services.bridge.config import BridgeConfig

        load_config(BridgeConfig, overrides={"sim.pests": -1.0}, env={})


def test_a_short_inspection_finds_a_pest_and_its_report_has_every_section(tmp_path):
    """Dracaena with 3 pest groups per dm^2, the planner's inspection for 45 s: the detector's
    fused pests include at least one true one, and the report shows coverage, pests by kind, the
    gallery, the map picture, the recall in time and the path."""
    from app.report import write_report

    def attempt(i: int):
        cfg = InspectMissionConfig(mission=MissionConfig(plant="dracaena", out_dir=str(tmp_path / f"attempt{i}"),
                                                         quiet=True), pests=3.0, budget_s=45.0)
        res = run_inspection(cfg)
        write_report(res.mission, inspection=res)
        return res

    res, failed = first_success(attempt, lambda r: r.figures.recall_all > 0,
                                lambda r: f"{r.mission.cause.value}: {r.mission.reason}; found {r.figures.recall_all}")
    assert res.figures.recall_all > 0, failed
    assert res.mission.cause in (PlannerCause.COVERAGE_REACHED, PlannerCause.BUDGET_EXHAUSTED, PlannerCause.NO_GOAL_STATE)
    assert res.mission.steps > 0 and len(res.figures.curve) > 0
    out = Path(res.mission.out_dir)
    text = (out / "report.md").read_text()
    for section in ("## Inspection", "**coverage**", "leaf undersides", "**pests found**", "### Gallery",
                    "### Recall in time", "### The path taken", "## Action log"):
        assert section in text, section
    for png in ("gallery.png", "pest-map.png", "recall.png", "trajectory.png"):
        assert (out / png).stat().st_size > 0, png
