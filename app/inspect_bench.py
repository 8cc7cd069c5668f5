"""``stembot bench inspect``: the inspection planner against the best simple baseline (issue 25.5).

Per plant (the paper's four presets and a crop with green stems) and seed, one inspection
mission per strategy (``app/inspect_mission.py``): ``planner`` (an ``inspect`` goal) and
``baseline`` (climb, a full turn round the stem every 3 cm), on the same plant, pests and
budget. Every figure is against the simulator's truth (``app/inspect_figures.py``): the recall
of the region's pests against time (leaf undersides, all), precision, and the coverage of leaf
undersides and stems. The target line of a plant and seed: the time ``T`` during which the
baseline finds at most 60 % of the underside pests (up to the moment it first passes 60 %; its
whole run when it never does), and the planner's underside recall by ``T`` (target >= 90 %),
with the planner's final precision (target >= 0.9).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

from app.inspect_figures import InspectionFigures, inspection_figures
from app.inspect_mission import STRATEGIES, InspectMissionConfig, run_inspection
from app.mission import MissionConfig

PLANTS = ("dracaena", "olea", "monstera", "ficus", "tomato")  # tomato: the crop with green stems
CHECKPOINTS_S = (30.0, 60.0, 120.0, 240.0)


@dataclass
class BenchConfig:
    """What the bench runs: plants x seeds x strategies, each mission with these settings."""

    plants: tuple[str, ...] = PLANTS
    seeds: tuple[int, ...] = (0,)
    strategies: tuple[str, ...] = STRATEGIES
    pests: float = 2.0
    budget_s: float = 120.0
    region: tuple[float, ...] | None = None
    out_dir: str = "out/bench-inspect"
    reports: bool = False                 # a full report per run (Chamfer, plots): slower
    timeout_s: float = 600.0


@dataclass
class RunRow:
    plant: str
    seed: int
    strategy: str
    cause: str
    duration_s: float
    actions: int
    figures: InspectionFigures | None = None
    error: str = ""

    def as_dict(self) -> dict:
        f = self.figures
        d = {"plant": self.plant, "seed": self.seed, "strategy": self.strategy, "cause": self.cause,
             "duration_s": round(self.duration_s, 1), "actions": self.actions, "error": self.error}
        if f is not None:
            d.update({"pests": len(f.truth_ids), "underside_pests": len(f.under_ids), "shown": len(f.seen_ids),
                      "recall_under": _r(f.recall_under), "recall_all": _r(f.recall_all),
                      "precision": _r(f.precision),
                      "coverage_under": _r(f.coverage_fraction("leaf_underside")),
                      "coverage_stem": _r(f.coverage_fraction("stem")),
                      "curve": [[round(p.t_s, 1), _r(p.recall_under), _r(p.recall_all), _r(p.precision)]
                                for p in f.curve]})
            for t in CHECKPOINTS_S:  # none past the run's end
                d[f"recall_under_{t:g}s"] = _r(f.recall_at(t)) if t <= self.duration_s + 1.0 else None
        return d


def _r(x: float | None) -> float | None:
    return None if x is None or x != x else round(float(x), 3)


def baseline_window_s(base: InspectionFigures, duration_s: float, level: float = 0.6) -> float:
    """How long the baseline finds at most ``level`` of the underside pests: until its recall
    first passes ``level``, or its whole run."""
    for p in base.curve:
        if p.recall_under > level + 1e-9:
            return p.t_s
    return duration_s


def target_rows(rows: list[RunRow]) -> list[dict]:
    """Per plant and seed with both strategies: the baseline's <= 60 % window and what the
    planner found within it."""
    out = []
    by = {(r.plant, r.seed, r.strategy): r for r in rows}
    for (plant, seed, strategy), r in by.items():
        if strategy != "planner":
            continue
        b = by.get((plant, seed, "baseline"))
        if b is None or r.figures is None or b.figures is None:
            continue
        window = baseline_window_s(b.figures, b.duration_s)
        got = r.figures.recall_at(window)
        prec = r.figures.precision
        out.append({"plant": plant, "seed": seed, "baseline_60_window_s": round(window, 1),
                    "baseline_recall_under": _r(b.figures.recall_under), "planner_recall_under_in_window": _r(got),
                    "planner_precision": _r(prec),
                    "target_met": bool(got >= 0.9 and prec == prec and prec >= 0.9)})
    return out


def run_bench(cfg: BenchConfig, say=print) -> list[RunRow]:
    """Every run, one after another (a run whose stack fails is a row with its error)."""
    from app.report import write_report
    from common.errors import StembotError

    rows = []
    jobs = [(p, s, st) for p in cfg.plants for s in cfg.seeds for st in cfg.strategies]
    for k, (plant, seed, strategy) in enumerate(jobs, 1):
        out = os.path.join(cfg.out_dir, plant, f"seed{seed}", strategy)
        icfg = InspectMissionConfig(mission=MissionConfig(plant=plant, seed=seed, out_dir=out, timeout_s=cfg.timeout_s),
                                    pests=cfg.pests, strategy=strategy, region=cfg.region, budget_s=cfg.budget_s)
        say(f"[bench inspect] run {k}/{len(jobs)}: {plant} seed {seed} {strategy}")
        t0 = time.monotonic()
        try:
            res = run_inspection(icfg)
            if cfg.reports:
                write_report(res.mission, inspection=res)
                figs = res.figures
            else:
                figs = inspection_figures(res)
            row = RunRow(plant, seed, strategy, res.mission.cause.value, res.mission.duration_s, res.mission.steps, figs)
        except StembotError as exc:
            row = RunRow(plant, seed, strategy, "stack_not_up", 0.0, 0, None, str(exc))
        rows.append(row)
        f = row.figures
        say(f"[bench inspect] run {k}/{len(jobs)}: {row.cause}, {row.actions} actions, {row.duration_s:.0f} s"
            + (f"; underside recall {f.recall_under:.2f}, precision {f.precision:.2f}" if f is not None else
               f"; {row.error}") + f" ({time.monotonic() - t0:.0f} s)")
    return rows


def format_tables(rows: list[RunRow], markdown: bool = False) -> str:
    """The per-run table (recall at the checkpoints, coverage) and the target table."""
    from cli.format import table

    runs = []
    for r in rows:
        d = r.as_dict()
        runs.append({"plant": r.plant, "seed": r.seed, "strategy": r.strategy, "end": r.cause,
                     "s": d["duration_s"], "actions": r.actions,
                     "underside pests": d.get("underside_pests"),
                     **{f"R_u@{t:g}s": d.get(f"recall_under_{t:g}s") for t in CHECKPOINTS_S},
                     "R_u end": d.get("recall_under"), "R_all end": d.get("recall_all"),
                     "precision": d.get("precision"), "cov under": d.get("coverage_under"),
                     "cov stem": d.get("coverage_stem")})
    text = table(runs, markdown=markdown, floats=".2f", missing="-")
    targets = target_rows(rows)
    if targets:
        text += "\n\n" + table(targets, markdown=markdown, floats=".2f", missing="-")
    return text


def write_outputs(rows: list[RunRow], out_dir: str) -> str:
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "inspect.json"), "w") as f:
        json.dump({"runs": [r.as_dict() for r in rows], "targets": target_rows(rows)}, f, indent=1)
    with open(os.path.join(out_dir, "inspect.md"), "w") as f:
        f.write(format_tables(rows, markdown=True) + "\n")
    return os.path.join(out_dir, "inspect.md")

