"""``stembot bench paper``: the paper's four experiments and the traversal bench in the simulator,
over several seeds, with the paper's figures beside ours.

Each plant runs as full missions (``app/mission.py run_mission``: every service its own process
on a router, the bridge hosting the simulated plant), one after another, once per seed
(``--runs N``: seeds 0..N-1, or ``--seeds``): the seed changes the plant's build and the
sensors' noise. The goals are the paper's (point goal on Dracaena and Ficus, visibility goal on
Olea and Monstera) or the traversal bench's (a 30 cm climb on each straight stem, the 90-degree
junction crossed onto the branch, the 50 mm curve followed to its end; ``sim/missions.py``), with
the paper's per-plant parameters: d_ToF becomes the bridge's ``pid.setpoint_m``, the linear step
delta_l the planner's UP/DOWN step (in voxels, scaled by the plant's delta_l over the paper's
usual 0.1 mm: Ficus steps twice as far; docs/planner.md).

Before each run the goal is planned on the plant's complete ground-truth map with the paper's
rules (``app/paper_rules.py``): a goal that no state reaches there is "unreachable by rule"
and never a success. After a visibility mission the planner reached, the robot's true final
camera pose is checked against the plant itself (``app/paper_truth.py``): a view the truth
does not confirm is a failure, cause ``target_not_seen`` (the live map may lack a leaf in front). Per plant the bench prints the success rate (k/N, first attempts), the
median time to goal and number of actions over successes, the Chamfer mean and median, the ATE
and the failures by typed cause (``app/paper_summary.py``), then one line per run; the
paper reports no steps, times or ATE per trial (shown as "-"). ``--json`` prints
``{"runs": [...], "plants": [...]}``; ``--out DIR`` keeps every run's report
(``DIR/<plant>/seed<k>/report.md``) and the tables (``DIR/paper.md``, ``DIR/paper.json``); without
it, failed runs' reports are kept under ``out/bench-paper/``.

A lab's own plant: ``--stem-mesh FILE --leaf-mesh FILE --goal X Y Z`` (or ``--visible X Y Z``)
runs that plant instead of the presets (with ``--plants`` as well, both). The exit status is 0
when every run reached its goal, 1 otherwise (the failures are printed), 2 on bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from typing import TYPE_CHECKING, Any

from cli.format import table

if TYPE_CHECKING:
    from common.messages import PlannerCause

PLANTS = ("dracaena", "olea", "monstera", "ficus")
CATEGORIES = ("all", "traversable", "obstacle")
STACK_NOT_UP = "stack_not_up"  # the run's stack never had poses and a map under the robot (its logs say why)
STATS = ("mean", "std", "median")


def _r(v: float | None, nd: int = 2) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else round(float(v), nd)


def paper_fields(plant: str) -> dict[str, Any]:
    """The paper's figures for ``plant`` as ``paper_*`` fields (None where it reports none)."""
    from sim.missions import PAPER, PAPER_TEXT

    p = PAPER.get(plant)
    row: dict[str, Any] = {"paper_goal_spec": p.goal_spec if p else None,
                           "paper_goal_location": list(p.goal_location) if p else None,
                           "paper_d_tof_mm": p.d_tof_mm if p else None,
                           "paper_delta_l_mm": p.delta_l_mm if p else None,
                           "paper_specimen": p.specimen if p else None,
                           "paper_reached": p.goal_reached if p else None,
                           "paper_steps": None, "paper_time_to_goal_s": None,
                           "paper_moving": round(PAPER_TEXT["moving_fraction"], 3) if p else None,
                           "paper_ate_rmse_mm": None}
    for cat in CATEGORIES:
        vals = p.chamfer_mm.get(cat) if p else None
        for k, stat in enumerate(STATS):
            row[f"paper_chamfer_{cat}_{stat}_mm"] = vals[k] if vals else None
    return row


def bench_row(name: str, mission, figures, *, step_voxels: float, out_dir: str = "", seed: int = 0,
              cause: PlannerCause | None = None, rule=None, attempt: int = 1) -> dict[str, Any]:
    """One flat row per run: our figures of one mission (``app.report.MissionFigures``), the run's
    seed, attempt and typed outcome (``cause``: the planner's ``PlannerCause`` value; ``rule``: the
    ``app.paper_rules.RuleCheck`` of its goal, None when not checked), and the paper's figures."""
    from app.paper_summary import outcome_of
    from common.messages import PlannerCause
    from sim.missions import planner_step_voxels

    row: dict[str, Any] = {
        "plant": name, "seed": int(seed), "attempt": int(attempt), "first_attempt": attempt == 1,
        "goal_kind": "point" if mission.goal_kind == "state" else "visibility",
        "feature": mission.extra.get("feature"),
        "goal": [round(float(v), 4) for v in mission.goal], "d_tof_mm": round(mission.d_tof_m * 1000, 1),
        "delta_l_voxels": round(planner_step_voxels(mission, step_voxels), 3), "delta_a_voxels": step_voxels,
        "reached": bool(figures.reached),
        "outcome": outcome_of(bool(figures.reached), rule is None or rule.reachable).value,
        "cause": None if cause is None else PlannerCause(cause).value, "reason": figures.reason,
        "rule_verdict": None if rule is None else rule.verdict.value, "rule_detail": None if rule is None else rule.detail,
        "steps": int(figures.steps),
        "time_to_goal_s": _r(figures.time_to_goal_s, 1), "moving": _r(figures.moving_fraction, 3),
        "ate_rmse_mm": _r(figures.ate_rmse_mm), "ate_aligned_rmse_mm": _r(figures.ate_aligned_mm),
    }
    for cat in CATEGORIES:
        vals = figures.chamfer.get(cat)
        for k, stat in enumerate(STATS):
            row[f"chamfer_{cat}_{stat}_mm"] = _r(vals[k]) if vals else None
        aligned = figures.chamfer_aligned.get(cat)
        row[f"chamfer_aligned_{cat}_mean_mm"] = _r(aligned[0]) if aligned else None
    for cls in ("traversable", "obstacle"):
        row[f"voxels_{cls}"] = int(figures.voxels.get(cls, 0))
    if out_dir:
        row["report"] = os.path.join(out_dir, "report.md")
    row.update(paper_fields(name))
    return row


def _fmt(v, kind: str = "num") -> str:
    if v is None:
        return "-"
    if kind == "bool":
        return "yes" if v else "NO"
    if kind == "pct":
        return f"{100 * v:.0f} %"
    if kind == "int":
        return str(int(v))
    if kind == "s":
        return f"{v:.1f}"
    return f"{v:.2f}"


def _ratio(a, b) -> str:
    if a is None or b is None or b == 0:
        return ""
    return f"{a / b:.2f}x"


def _chamfer_cell(row: dict, prefix: str, cat: str) -> str:
    m, s, med = (row.get(f"{prefix}chamfer_{cat}_{st}_mm") for st in STATS)
    if m is None:
        return "-"
    return f"{m:.2f} ± {s:.2f} ({med:.2f})"


def format_table(rows: list[dict], label=lambda r: r["plant"]) -> str:
    """Per run: ours, the paper's, and ours / paper where both exist (Markdown table); ``label``
    names a run's first cell (the plant, or the plant and seed over several seeds)."""
    head = ["plant", "", "goal", "reached", "steps", "time to goal s", "moving",
            "Chamfer all mm: mean ± std (median)", "traversable", "obstacle", "SLAM ATE mm"]
    lines: list[list[str]] = []
    for r in rows:
        lines.append([label(r), "ours", r["goal_kind"], _fmt(r["reached"], "bool"), _fmt(r["steps"], "int"),
                      _fmt(r["time_to_goal_s"], "s"), _fmt(r["moving"], "pct")]
                     + [_chamfer_cell(r, "", c) for c in CATEGORIES] + [_fmt(r["ate_rmse_mm"])])
        if r.get("paper_goal_spec") is None:
            continue
        lines.append(["", "paper", r["paper_goal_spec"], _fmt(r["paper_reached"], "bool"),
                      _fmt(r["paper_steps"], "int"), _fmt(r["paper_time_to_goal_s"], "s"),
                      _fmt(r["paper_moving"], "pct")]
                     + [_chamfer_cell(r, "paper_", c) for c in CATEGORIES] + [_fmt(r["paper_ate_rmse_mm"])])
        lines.append(["", "ours / paper", "", "", "", "", _ratio(r["moving"], r["paper_moving"])]
                     + [_ratio(r.get(f"chamfer_{c}_mean_mm"), r.get(f"paper_chamfer_{c}_mean_mm")) + " (mean)"
                        if r.get(f"chamfer_{c}_mean_mm") is not None and r.get(f"paper_chamfer_{c}_mean_mm") else ""
                        for c in CATEGORIES] + [""])
    return table(lines, head, markdown=True)


def _say(text: str) -> None:
    print(f"[bench paper {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def seeds_of(args: argparse.Namespace) -> list[int]:
    """The seeds to run: ``--seeds`` as given, else 0..``--runs``-1. One clear error on bad input."""
    from common.errors import StembotError

    if args.seeds is not None:
        bad = [k for k in args.seeds if k < 0]
        if bad:
            raise StembotError(f"--seeds must be >= 0, got {', '.join(map(str, bad))}")
        if len(set(args.seeds)) != len(args.seeds):
            raise StembotError(f"--seeds lists a seed twice: {' '.join(map(str, args.seeds))}")
        return list(args.seeds)
    if args.runs < 1:
        raise StembotError(f"--runs must be >= 1, got {args.runs}")
    return list(range(args.runs))


def _check_retries(args: argparse.Namespace) -> None:
    from common.errors import StembotError

    if args.retries < 0:
        raise StembotError(f"--retries must be >= 0, got {args.retries}")


def _jobs(args: argparse.Namespace) -> list[tuple[str, dict]]:
    """(plant name, its MissionConfig plant options) per plant to run; checks the plant names."""
    from app.mission import plant_options
    from common.errors import StembotError
    from sim.plants import list_plants

    own = plant_options(args)
    imported = own["stem_mesh"] is not None or own["leaf_mesh"] is not None
    plants = list(args.plants) if args.plants else ([] if imported else list(PLANTS))
    known = set(list_plants())
    bad = [p for p in plants if p not in known]
    if bad:
        raise StembotError(f"unknown plant(s) {', '.join(bad)}; presets: {', '.join(sorted(known))}")
    jobs: list[tuple[str, dict]] = [(p, {"d_tof_m": own["d_tof_m"]}) for p in plants]
    if imported or own["goal"] is not None or own["visible"] is not None:
        if not imported and len(plants) != 1:
            raise StembotError("--goal/--visible on a preset need exactly one --plants entry")
        if imported:
            jobs.append(("", own))
        else:
            jobs = [(plants[0], own)]
    return jobs


def _run_one(name: str, cfg, attempt: int, keep_all: bool) -> dict[str, Any]:
    """One mission, its goal's rule check on the complete map (in a thread while the mission's
    stack starts: the check takes seconds, the mission minutes), and its row; its report is
    written when ``keep_all`` or when it was not a success."""
    from concurrent.futures import ThreadPoolExecutor

    from app.paper_rules import RuleCheckConfig, check_goal
    from app.paper_summary import RunOutcome
    from app.paper_truth import NOT_AT_GOAL, STATE_GOAL_TOLERANCE_M, TARGET_NOT_SEEN, final_body_error, final_view_seen
    from app.mission import build_mission, run_mission
    from app.report import figures as mission_figures, write_report

    from app.report import MissionFigures
    from common.errors import StembotError

    plant, mission, _ = build_mission(cfg)
    with ThreadPoolExecutor(1) as pool:
        checking = pool.submit(check_goal, plant, mission, RuleCheckConfig(step_voxels=cfg.step_voxels))
        try:
            with contextlib.redirect_stdout(sys.stderr):  # progress on stderr: stdout is the table / JSON
                result = run_mission(cfg)
        except StembotError as exc:  # the stack never came up: a failed run with its cause, not the bench's end
            rule = checking.result()
            _say(f"{name} seed {cfg.seed}: the mission did not start: {exc}")
            nan = float("nan")
            figs = MissionFigures(reached=False, reason=str(exc), steps=0, time_to_goal_s=nan, moving_fraction=nan,
                                  ate_rmse_mm=nan, chamfer={}, voxels={})
            row = bench_row(name, mission, figs, step_voxels=cfg.step_voxels, out_dir="", seed=cfg.seed,
                            rule=rule, attempt=attempt)
            row["target_seen_truth"] = row["goal_error_truth_mm"] = None
            if row["outcome"] == RunOutcome.FAILED:
                row["cause"] = STACK_NOT_UP
            row["logs"] = os.path.join(cfg.out_dir, "logs")
            return row
        rule = checking.result()
    if not rule.reachable:
        _say(f"{name} seed {cfg.seed}: goal unreachable by the paper's rules ({rule.verdict}: {rule.detail}): "
             "not counted as a success")
    with contextlib.redirect_stdout(sys.stderr):
        figs = mission_figures(result, result.plant)
        seen = off = None
        if result.mission.goal_kind == "state" and figs.reached:
            with result.log.lock:
                truth = dict(result.log.truth)
            off = final_body_error(result.mission.goal, truth)
            if off is not None and off > STATE_GOAL_TOLERANCE_M:
                _say(f"{name} seed {cfg.seed}: the planner reached its goal, but the true body ended "
                     f"{off * 1000:.0f} mm from it: not counted as a success")
        if result.mission.goal_kind == "visibility" and figs.reached:
            # the planner's "reached" is on its live map; the simulator's truth has the last word
            with result.log.lock:
                truth = dict(result.log.truth)
            seen = final_view_seen(result.plant, result.mission.goal, truth)
            if seen is False:
                _say(f"{name} seed {cfg.seed}: the planner reached its view, but the true final camera does "
                     "not see the target: not counted as a success")
        at_goal = off is None or off <= STATE_GOAL_TOLERANCE_M
        ok = figs.reached and rule.reachable and seen is not False and at_goal
        report = write_report(result) if keep_all or not ok else ""
    row = bench_row(name, result.mission, figs, step_voxels=cfg.step_voxels, out_dir=cfg.out_dir if report else "",
                    seed=cfg.seed, cause=result.cause, rule=rule, attempt=attempt)
    row["target_seen_truth"] = seen
    row["goal_error_truth_mm"] = None if off is None else round(off * 1000, 1)
    if seen is False and row["outcome"] == RunOutcome.REACHED:
        row["outcome"], row["cause"] = RunOutcome.FAILED.value, TARGET_NOT_SEEN
    if not at_goal and row["outcome"] == RunOutcome.REACHED:
        row["outcome"], row["cause"] = RunOutcome.FAILED.value, NOT_AT_GOAL
    return row


def run(args: argparse.Namespace) -> tuple[list[dict], list[str]]:
    """Run every plant over every seed (a failed run again up to ``--retries`` times); returns
    the rows (one per attempt) and the failures ("plant seed k: outcome (cause)")."""
    import dataclasses

    from app.paper_summary import RunOutcome
    from app.mission import MissionConfig, build_mission, imported_name

    seeds = seeds_of(args)
    _check_retries(args)
    jobs = _jobs(args)
    out_root = args.out or os.path.join("out", "bench-paper")
    cfgs = []
    for plant, opts in jobs:
        for seed in seeds:
            cfg = MissionConfig(plant=plant or "imported", seed=seed, climb_m=args.climb, timeout_s=args.timeout,
                                quiet=False, **opts)
            name = imported_name(cfg) if cfg.stem_mesh else plant
            cfg.out_dir = os.path.join(out_root, name, f"seed{seed}")
            build_mission(cfg)  # every plant and goal checked before the first mission starts
            cfgs.append((name, cfg))
    rows, failures = [], []
    for k, (name, cfg) in enumerate(cfgs, 1):
        for attempt in range(1, args.retries + 2):
            run_cfg = cfg if attempt == 1 else dataclasses.replace(cfg, out_dir=f"{cfg.out_dir}-attempt{attempt}")
            _say(f"run {k}/{len(cfgs)}: {name} seed {cfg.seed}" + (f", attempt {attempt}" if attempt > 1 else ""))
            t0 = time.monotonic()
            row = _run_one(name, run_cfg, attempt, keep_all=bool(args.out))
            rows.append(row)
            _say(f"run {k}/{len(cfgs)}: {name} seed {cfg.seed}: {row['outcome']}"
                 + (f" ({row['cause'] or row['reason']})" if row["outcome"] != RunOutcome.REACHED else "")
                 + f" after {row['steps']} actions, {row['time_to_goal_s']} s; Chamfer all {row['chamfer_all_mean_mm']} mm; "
                 f"ATE {row['ate_rmse_mm']} mm ({time.monotonic() - t0:.0f} s)")
            if row["outcome"] != RunOutcome.FAILED:
                break  # reached, or unreachable by rule: another attempt cannot change it
        if row["outcome"] != RunOutcome.REACHED:
            failures.append(f"{name} seed {cfg.seed}: {row['outcome']} ({row['cause'] or row['reason']})")
    return rows, failures
