"""``stembot bench paper``: the paper's four experiments in the simulator, and its figures beside ours.

Each plant runs as one full mission (``cli/mission.py run_mission``: every service its own
process on a router, the bridge hosting the simulated plant), one after another, with the
paper's goal specification (point goal on Dracaena and Ficus, visibility goal on Olea and
Monstera; ``sim/missions.py``) and its per-plant parameters: d_ToF becomes the bridge's
``pid.setpoint_m``, the linear step delta_l the planner's UP/DOWN step (in voxels, scaled by the
plant's delta_l over the paper's usual 0.1 mm: Ficus steps twice as far; docs/planner.md).

The table has, per plant, our row, the paper's row and their ratio: goal reached, actions
(steps), time from goal to reached, fraction of that time the robot moved, one-way Chamfer
distance of the map to the plant's ground truth (all, traversable, obstacle: mean, std, median
in mm) and the SLAM ATE. The paper's Chamfer figures are read off its Fig. "chamfer metrics";
it reports no steps, times or ATE per trial (shown as "-"), and its moving fraction is its
300 ms of motion per 1.3 s. ``--json`` prints one flat JSON object per plant (ours and
``paper_*`` fields), ``--out DIR`` keeps each mission's report (``DIR/<plant>/report.md``) and
the table (``DIR/paper.md``, ``DIR/paper.json``).

A lab's own plant: ``--stem-mesh FILE --leaf-mesh FILE --goal X Y Z`` (or ``--visible X Y Z``)
runs that plant instead of the presets (with ``--plants`` as well, both). The exit status is 0
when every goal was reached, 1 otherwise (the reasons are printed), 2 on bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from typing import Any

PLANTS = ("dracaena", "olea", "monstera", "ficus")
CATEGORIES = ("all", "traversable", "obstacle")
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


def bench_row(name: str, mission, figures, *, step_voxels: float, out_dir: str = "") -> dict[str, Any]:
    """One flat row: our figures of one mission (``cli.report.MissionFigures``) and the paper's."""
    from sim.missions import planner_step_voxels

    row: dict[str, Any] = {
        "plant": name, "goal_kind": "point" if mission.goal_kind == "state" else "visibility",
        "goal": [round(float(v), 4) for v in mission.goal], "d_tof_mm": round(mission.d_tof_m * 1000, 1),
        "delta_l_voxels": round(planner_step_voxels(mission, step_voxels), 3), "delta_a_voxels": step_voxels,
        "reached": bool(figures.reached), "reason": figures.reason, "steps": int(figures.steps),
        "time_to_goal_s": _r(figures.time_to_goal_s, 1), "moving": _r(figures.moving_fraction, 3),
        "ate_rmse_mm": _r(figures.ate_rmse_mm),
    }
    for cat in CATEGORIES:
        vals = figures.chamfer.get(cat)
        for k, stat in enumerate(STATS):
            row[f"chamfer_{cat}_{stat}_mm"] = _r(vals[k]) if vals else None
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


def format_table(rows: list[dict]) -> str:
    """Per plant: ours, the paper's, and ours / paper where both exist (Markdown table)."""
    head = ["plant", "", "goal", "reached", "steps", "time to goal s", "moving",
            "Chamfer all mm: mean ± std (median)", "traversable", "obstacle", "SLAM ATE mm"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ours = [r["plant"], "ours", r["goal_kind"], _fmt(r["reached"], "bool"), _fmt(r["steps"], "int"),
                _fmt(r["time_to_goal_s"], "s"), _fmt(r["moving"], "pct")] + \
               [_chamfer_cell(r, "", c) for c in CATEGORIES] + [_fmt(r["ate_rmse_mm"])]
        lines.append("| " + " | ".join(ours) + " |")
        if r.get("paper_goal_spec") is None:
            continue
        paper = ["", "paper", r["paper_goal_spec"], _fmt(r["paper_reached"], "bool"), _fmt(r["paper_steps"], "int"),
                 _fmt(r["paper_time_to_goal_s"], "s"), _fmt(r["paper_moving"], "pct")] + \
                [_chamfer_cell(r, "paper_", c) for c in CATEGORIES] + [_fmt(r["paper_ate_rmse_mm"])]
        lines.append("| " + " | ".join(paper) + " |")
        ratio = ["", "ours / paper", "", "", "", "", _ratio(r["moving"], r["paper_moving"])] + \
                [_ratio(r.get(f"chamfer_{c}_mean_mm"), r.get(f"paper_chamfer_{c}_mean_mm")) + " (mean)"
                 if r.get(f"chamfer_{c}_mean_mm") is not None and r.get(f"paper_chamfer_{c}_mean_mm") else ""
                 for c in CATEGORIES] + [""]
        lines.append("| " + " | ".join(ratio) + " |")
    return "\n".join(lines)


def _say(text: str) -> None:
    print(f"[bench paper {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> tuple[list[dict], list[str]]:
    """Run the missions; returns the rows and the failures ("plant: reason")."""
    from cli.mission import MissionConfig, build_mission, imported_name, plant_options, run_mission
    from cli.report import figures as mission_figures, write_report
    from sim.plants import list_plants

    own = plant_options(args)
    imported = own["stem_mesh"] is not None or own["leaf_mesh"] is not None
    plants = list(args.plants) if args.plants else ([] if imported else list(PLANTS))
    known = set(list_plants())
    bad = [p for p in plants if p not in known]
    if bad:
        from common.errors import StembotError

        raise StembotError(f"unknown plant(s) {', '.join(bad)}; presets: {', '.join(sorted(known))}")
    jobs: list[tuple[str, dict]] = [(p, {}) for p in plants]
    if imported or own["goal"] is not None or own["visible"] is not None:
        if not imported and len(plants) != 1:
            from common.errors import StembotError

            raise StembotError("--goal/--visible on a preset need exactly one --plants entry")
        if imported:
            jobs.append(("", own))
        else:
            jobs = [(plants[0], own)]
    out_root = args.out or os.path.join("out", "bench-paper")
    cfgs = []
    for plant, opts in jobs:
        cfg = MissionConfig(plant=plant or "imported", seed=args.seed, climb_m=args.climb, timeout_s=args.timeout,
                            quiet=False, **(opts or {"d_tof_m": own["d_tof_m"]}))
        name = imported_name(cfg) if cfg.stem_mesh else plant
        cfg.out_dir = os.path.join(out_root, name)
        build_mission(cfg)  # every plant and goal checked before the first mission starts
        cfgs.append((name, cfg))
    rows, failures = [], []
    for k, (name, cfg) in enumerate(cfgs, 1):
        _say(f"mission {k}/{len(cfgs)}: {name}")
        t0 = time.monotonic()
        with contextlib.redirect_stdout(sys.stderr):  # progress on stderr: stdout is the table / JSON
            result = run_mission(cfg)
            figs = mission_figures(result, result.plant)
            report = write_report(result) if args.out else ""
        row = bench_row(name, result.mission, figs, step_voxels=cfg.step_voxels,
                        out_dir=cfg.out_dir if report else "")
        rows.append(row)
        state = "reached" if row["reached"] else f"NOT reached ({row['reason']})"
        _say(f"{name}: {state} after {row['steps']} actions, {row['time_to_goal_s']} s; "
             f"Chamfer all {row['chamfer_all_mean_mm']} mm; ATE {row['ate_rmse_mm']} mm "
             f"({time.monotonic() - t0:.0f} s)")
        if not row["reached"]:
            failures.append(f"{name}: {row['reason']}")
    return rows, failures


def cmd_paper(args: argparse.Namespace) -> int:
    rows, failures = run(args)
    table = format_table(rows)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "paper.json"), "w") as f:
            json.dump(rows, f, indent=1)
        with open(os.path.join(args.out, "paper.md"), "w") as f:
            f.write(table + "\n")
    print(json.dumps(rows, indent=1) if args.json else table, flush=True)
    if failures:
        print("stembot bench paper: goal not reached on " + "; ".join(failures), file=sys.stderr)
        return 1
    return 0


EXAMPLES = """examples:
  stembot bench paper                              # the four plants (about 1-3 min each on a laptop)
  stembot bench paper --plants dracaena olea --json
  stembot bench paper --out out/paper              # keep each mission's report and the table
  stembot bench paper --stem-mesh scan/stem.ply --leaf-mesh scan/leaves.ply --goal 0.01 0 0.25
"""


def add_arguments(sub: argparse._SubParsersAction) -> None:
    from cli.mission import add_plant_arguments

    bench = sub.add_parser("bench", help="system benchmarks (the paper's table)",
                           description="System benchmarks over the whole stack.\n\n" + EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = bench.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    p = bsub.add_parser("paper", help="the paper's four plant experiments, our figures beside the paper's",
                        description=EXAMPLES + "\n" + __doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plants", nargs="+", metavar="PLANT", help=f"presets to run (default: {' '.join(PLANTS)})")
    p.add_argument("--json", action="store_true", help="print the rows as a JSON list of flat objects")
    p.add_argument("--out", metavar="DIR", help="keep each mission's report in DIR/<plant>/ and the table in DIR")
    p.add_argument("--seed", type=int, default=0, help="plant and sensor noise seed (default 0)")
    p.add_argument("--timeout", type=float, default=480.0, help="give up on a goal after this many seconds (default 480)")
    p.add_argument("--climb", type=float, default=None, help=argparse.SUPPRESS)  # tests: shorter point-goal climbs
    add_plant_arguments(p)
    p.set_defaults(func=cmd_paper)
