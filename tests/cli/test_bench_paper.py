"""``stembot bench paper --runs N``: the per-plant figures over seeds, the rows per run, the rule
check that tells an unreachable goal from a failed run, and the command's argument checks.

No live mission runs here: the runner is replaced by one that returns known figures, so the
aggregation, the JSON and the report folders are checked against numbers put in. The live
bench is ``tests/mission/test_mission_paper.py``."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import app.paper_bench as bp
from app.paper_bench import bench_row
from app.paper_rules import RuleCheck, Verdict, check_goal
from app.paper_summary import RunOutcome, format_summary, outcome_of, summarize
from cli.main import main
from app.report import MissionFigures
from sim.missions import mission_for
from sim.plants import make_plant

REACHABLE = RuleCheck(Verdict.REACHABLE, 10, 40)
NEVER = RuleCheck(Verdict.NO_GOAL_STATE, detail="no stem point of the complete map sees the target")


def _figs(reached: bool, steps: int, t: float, chamfer_mean: float, chamfer_median: float, ate: float,
          reason: str = "") -> MissionFigures:
    return MissionFigures(reached, reason or ("goal reached" if reached else "timeout"), steps, t, 0.5, ate,
                          {"all": (chamfer_mean, 1.0, chamfer_median)}, {"traversable": 10, "obstacle": 20})


@pytest.fixture(scope="module")
def dracaena_mission():
    return mission_for(make_plant("dracaena"))


def _row(mission, seed, figs, cause=None, rule=REACHABLE, attempt=1, plant="dracaena"):
    return bench_row(plant, mission, figs, step_voxels=2.5, seed=seed, cause=cause, rule=rule, attempt=attempt)


def test_success_rate_and_medians_count_successes_only(dracaena_mission):
    m = dracaena_mission
    rows = [_row(m, 0, _figs(True, 40, 30.0, 5.0, 4.0, 3.0)),
            _row(m, 1, _figs(True, 60, 50.0, 7.0, 6.0, 5.0)),
            _row(m, 2, _figs(True, 50, 42.0, 9.0, 8.0, 7.0)),
            _row(m, 3, _figs(False, 900, 480.0, 11.0, 10.0, 9.0), cause="no_path")]
    (s,) = summarize(rows)
    assert (s.successes, s.runs, s.success_rate) == (3, 4, 0.75)
    assert s.median_time_to_goal_s == 42.0 and s.median_actions == 50  # the failed run's 480 s / 900 not in
    assert s.chamfer_all_mean_mm == 8.0 and s.chamfer_all_median_mm == 7.0  # maps of every run
    assert s.ate_rmse_mm == 6.0
    assert s.causes == {"no_path": 1} and s.failed_seeds == [3]
    assert s.paper["paper_chamfer_all_mean_mm"] == 3.43
    table = format_summary([s])
    assert "| dracaena | ours | point | 3/4 | 42.0 | 50 | 8.00 | 7.00 | 6.00 | no_path: 1 (seeds 3) |" in table
    assert "|  | paper | point | reached | - | - | 3.43 | 2.65 | - |" in table


def test_a_goal_unreachable_by_rule_is_its_own_outcome_never_a_success(dracaena_mission):
    assert outcome_of(True, False) is RunOutcome.UNREACHABLE_BY_RULE
    assert outcome_of(False, True) is RunOutcome.FAILED and outcome_of(True, True) is RunOutcome.REACHED
    m = dracaena_mission
    rows = [_row(m, 0, _figs(True, 40, 30.0, 5.0, 4.0, 3.0), rule=NEVER),  # the planner said "reached"
            _row(m, 1, _figs(False, 3, 9.0, 5.0, 4.0, 3.0), cause="no_goal_state", rule=NEVER)]
    assert [r["outcome"] for r in rows] == ["unreachable_by_rule"] * 2
    assert rows[0]["rule_verdict"] == "no_goal_state" and "sees the target" in rows[0]["rule_detail"]
    (s,) = summarize(rows)
    assert s.successes == 0 and s.unreachable_by_rule == 2 and s.median_time_to_goal_s is None
    assert s.causes == {"unreachable_by_rule": 2}


def test_later_attempts_do_not_change_the_first_attempt_rate(dracaena_mission):
    m = dracaena_mission
    rows = [_row(m, 0, _figs(False, 9, 100.0, 5.0, 4.0, 3.0), cause="tracking_lost"),
            _row(m, 0, _figs(True, 40, 30.0, 5.0, 4.0, 3.0), attempt=2)]
    assert [r["first_attempt"] for r in rows] == [True, False]
    (s,) = summarize(rows)
    assert (s.successes, s.runs) == (0, 1) and s.causes == {"tracking_lost": 1}


def _fake_runner(calls):
    """Stands in for a live mission: seed 1 fails (cause no_path), the others reach the goal."""
    def run_one(name, cfg, attempt, keep_all):
        from app.mission import build_mission

        calls.append((name, cfg.seed, attempt, cfg.out_dir, keep_all))
        _, mission, _ = build_mission(cfg)
        ok = cfg.seed != 1
        return bench_row(name, mission, _figs(ok, 30 + cfg.seed, 20.0 + cfg.seed, 5.0, 4.0, 2.0),
                         step_voxels=cfg.step_voxels, seed=cfg.seed, cause=None if ok else "no_path",
                         rule=REACHABLE, attempt=attempt, out_dir=cfg.out_dir if (keep_all or not ok) else "")
    return run_one


def test_json_has_a_row_per_run_and_a_summary_per_plant(monkeypatch, capsys, tmp_path):
    calls = []
    monkeypatch.setattr(bp, "_run_one", _fake_runner(calls))
    rc = main(["bench", "paper", "--plants", "bench_16mm", "bench_curve50", "--runs", "3", "--json",
               "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1  # seed 1 failed on both plants
    doc = json.loads(out)
    runs = doc["runs"]
    assert [(r["plant"], r["seed"]) for r in runs] == [(p, k) for p in ("bench_16mm", "bench_curve50") for k in range(3)]
    for r in runs:
        for key in ("plant", "seed", "goal_kind", "reached", "outcome", "cause", "reason", "time_to_goal_s", "steps",
                    "chamfer_all_mean_mm", "chamfer_all_median_mm", "ate_rmse_mm", "first_attempt"):
            assert key in r, key
        assert r["report"] == str(tmp_path / r["plant"] / f"seed{r['seed']}" / "report.md")
    assert runs[1]["outcome"] == "failed" and runs[1]["cause"] == "no_path" and runs[0]["outcome"] == "reached"
    assert [r["feature"] for r in runs[::3]] == ["straight", "curve"]
    plants = {p["plant"]: p for p in doc["plants"]}
    assert plants["bench_16mm"]["successes"] == 2 and plants["bench_16mm"]["runs"] == 3
    assert plants["bench_16mm"]["median_actions"] == 31 and plants["bench_16mm"]["causes"] == {"no_path": 1}
    assert {c[3] for c in calls} == {str(tmp_path / p / f"seed{k}") for p in ("bench_16mm", "bench_curve50")
                                     for k in range(3)}
    ended = [line for line in err.splitlines() if re.match(r"\[bench paper [\d:]+\] run \d/6: \S+ seed \d: (reached|failed)", line)]
    assert len(ended) == 6  # one line per run when it ends
    assert json.loads((tmp_path / "paper.json").read_text())["plants"][0]["plant"] == "bench_16mm"
    assert "| bench_16mm | ours | point | 2/3 |" in (tmp_path / "paper.md").read_text()


def test_a_failed_run_is_retried_and_counted_at_its_first_attempt(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(bp, "_run_one", _fake_runner(calls))
    rc = main(["bench", "paper", "--plants", "bench_16mm", "--seeds", "1", "2", "--retries", "1", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert [(c[1], c[2]) for c in calls] == [(1, 1), (1, 2), (2, 1)]  # only the failed seed again
    assert calls[1][3].endswith("seed1-attempt2") and not calls[0][4]  # no --out: only failures keep reports
    assert [r["first_attempt"] for r in doc["runs"]] == [True, False, True]
    assert doc["plants"][0]["successes"] == 1 and doc["plants"][0]["runs"] == 2


@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs must be >= 1"),
    (["--seeds", "-1"], "--seeds must be >= 0"),
    (["--seeds", "2", "2"], "lists a seed twice"),
    (["--retries", "-1"], "--retries must be >= 0"),
    (["--plants", "nosuchplant"], "unknown plant"),
])
def test_bad_arguments_get_one_clear_error_before_any_mission(monkeypatch, capsys, argv, message):
    monkeypatch.setattr(bp, "_run_one", lambda *a, **k: pytest.fail("a mission started"))
    assert main(["bench", "paper", *argv]) == 2
    assert message in capsys.readouterr().err


def test_runs_and_seeds_together_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "paper", "--runs", "2", "--seeds", "1"])
    assert exc.value.code == 2 and "not allowed with" in capsys.readouterr().err


def test_the_rule_check_tells_a_goal_nobody_reaches_from_a_reachable_one():
    plant = make_plant("bench_16mm")
    m = mission_for(plant)
    ok = check_goal(plant, m)
    assert ok.verdict is Verdict.REACHABLE and ok.actions > 10 and ok.goal_states > 0
    far = dataclasses.replace(m, goal=np.array([0.0, 0.0, 1.5]))  # a metre above the stem's tip
    assert check_goal(plant, far).verdict is Verdict.NO_GOAL_STATE
    hidden = dataclasses.replace(m, goal_kind="visibility", goal=np.array([0.0, 0.0, 1.5]))  # out of every camera's range
    assert check_goal(plant, hidden).verdict is Verdict.NO_GOAL_STATE


@pytest.mark.parametrize("name", ["bench_7mm", "bench_33mm", "bench_junction90", "bench_curve50"])
def test_every_traversal_goal_is_reachable_by_the_papers_rules(name):
    plant = make_plant(name)
    assert check_goal(plant, mission_for(plant)).reachable


def test_a_visibility_mission_takes_the_first_target_candidate_its_check_accepts():
    """``mission_for``'s ``accept``: candidates in order (out of range first, then the other
    quarter turn, then higher up); none accepted gives the first, marked as such."""
    plant = make_plant("olea", seed=0)
    seen = []

    def third(m):
        seen.append(m.extra["candidate"])
        return m.extra["candidate"] == 2

    m = mission_for(plant, accept=third)
    assert seen == [0, 1, 2] and m.extra["candidate"] == 2 and m.extra["accepted"] is True
    first = mission_for(plant)
    assert first.extra["candidate"] == 0 and np.allclose(first.goal, mission_for(plant, accept=lambda m: False).goal)
    assert mission_for(plant, accept=lambda m: False).extra["accepted"] is False
    assert m.extra["target_s"] >= first.extra["target_s"] and m.goal_kind == "visibility"


def test_the_olea_mission_on_seed_0_is_one_the_papers_rules_reach():
    """Seed 0's first candidate is seen by no stem point (the bench counted it unreachable by
    rule); the mission the app builds takes the next one that the rule check reaches."""
    from app.mission import MissionConfig, build_mission

    plant, mission, _ = build_mission(MissionConfig(plant="olea", seed=0))
    assert check_goal(plant, mission_for(plant)).verdict is Verdict.NO_GOAL_STATE
    assert mission.extra["accepted"] is True and mission.extra["candidate"] > 0
    assert check_goal(plant, mission).reachable


def test_a_stack_that_never_comes_up_is_a_failed_run_and_the_bench_goes_on(monkeypatch, capsys):
    import app.mission
    import app.paper_rules
    from common.errors import StembotError

    calls = []

    def run_mission(cfg):
        calls.append(cfg.seed)
        raise StembotError("the stack did not come up within 90 s (not alive: none; poses: 831, map voxels: 0)")

    monkeypatch.setattr(app.mission, "run_mission", run_mission)
    monkeypatch.setattr(app.paper_rules, "check_goal", lambda *a, **k: REACHABLE)
    rc = main(["bench", "paper", "--plants", "bench_7mm", "--runs", "2", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1 and calls == [0, 1]  # the second run ran after the first one's failure
    assert [(r["outcome"], r["cause"]) for r in doc["runs"]] == [("failed", "stack_not_up")] * 2
    assert "map voxels: 0" in doc["runs"][0]["reason"]
    assert doc["plants"][0]["successes"] == 0 and doc["plants"][0]["causes"] == {"stack_not_up": 2}
