"""Per-plant figures of ``stembot bench paper --runs N``: success rate, medians over successes, map
and SLAM accuracy over all runs, and the causes of the failures.

A run is a success when the planner reported the goal reached *and* the goal is reachable by the
paper's own rules (``app.paper_rules``): a goal nobody can reach by rule is its own outcome,
never a success. Time to goal and actions are medians over successes only (a failed run's time is
the time limit or wherever it gave up, not a time to goal). Chamfer and ATE are over every run
that has them: the map and the trajectory are measured whether or not the goal was reached.
"""

from __future__ import annotations

import statistics
from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from cli.format import table


class RunOutcome(StrEnum):
    """One run's outcome in the bench."""

    REACHED = "reached"                       # the planner reached a goal that is reachable by rule
    FAILED = "failed"                         # a reachable goal, not reached (its cause says why)
    UNREACHABLE_BY_RULE = "unreachable_by_rule"  # no goal state on the complete map, or none connected


def outcome_of(reached: bool, reachable_by_rule: bool) -> RunOutcome:
    """The bench's outcome of one run from the planner's answer and the rule check's."""
    if not reachable_by_rule:
        return RunOutcome.UNREACHABLE_BY_RULE
    return RunOutcome.REACHED if reached else RunOutcome.FAILED


def _median(values: list[float]) -> float | None:
    return round(statistics.median(values), 2) if values else None


def _mean(values: list[float]) -> float | None:
    return round(statistics.fmean(values), 2) if values else None


@dataclass
class PlantSummary:
    """The bench's figures for one plant over its runs (``summarize``)."""

    plant: str
    goal_kind: str
    runs: int
    successes: int
    unreachable_by_rule: int
    median_time_to_goal_s: float | None       # over successes
    median_actions: float | None              # over successes
    chamfer_all_mean_mm: float | None         # mean over runs of each run's mean
    chamfer_all_median_mm: float | None       # median over runs of each run's median
    ate_rmse_mm: float | None                 # mean over runs
    causes: dict[str, int] = field(default_factory=dict)  # failed and unreachable runs by cause
    failed_seeds: list[int] = field(default_factory=list)
    paper: dict[str, Any] = field(default_factory=dict)   # the paper's figures (``paper_*`` fields)

    @property
    def success_rate(self) -> float:
        return self.successes / self.runs if self.runs else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"plant": self.plant, "goal_kind": self.goal_kind, "runs": self.runs, "successes": self.successes,
                "success_rate": round(self.success_rate, 3), "unreachable_by_rule": self.unreachable_by_rule,
                "median_time_to_goal_s": self.median_time_to_goal_s, "median_actions": self.median_actions,
                "chamfer_all_mean_mm": self.chamfer_all_mean_mm, "chamfer_all_median_mm": self.chamfer_all_median_mm,
                "ate_rmse_mm": self.ate_rmse_mm, "causes": dict(self.causes), "failed_seeds": list(self.failed_seeds),
                **self.paper}


def summarize(rows: list[dict[str, Any]]) -> list[PlantSummary]:
    """One summary per plant, in the order the plants first appear in ``rows`` (the bench's
    per-run rows: ``outcome``, ``cause``, ``time_to_goal_s``, ``steps``, ``chamfer_all_*``,
    ``ate_rmse_mm``, ``seed`` and the ``paper_*`` fields). First attempts only: a retried run's
    later attempts (``first_attempt`` false) do not change the rates."""
    by_plant: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("first_attempt", True):
            by_plant.setdefault(r["plant"], []).append(r)
    out = []
    for plant, runs in by_plant.items():
        ok = [r for r in runs if r["outcome"] == RunOutcome.REACHED]
        bad = [r for r in runs if r["outcome"] != RunOutcome.REACHED]
        causes = Counter(RunOutcome.UNREACHABLE_BY_RULE.value if r["outcome"] == RunOutcome.UNREACHABLE_BY_RULE
                         else (r.get("cause") or "unknown") for r in bad)

        def vals(key: str, of: list[dict[str, Any]]) -> list[float]:
            return [float(r[key]) for r in of if r.get(key) is not None]

        out.append(PlantSummary(
            plant, runs[0]["goal_kind"], len(runs), len(ok),
            sum(r["outcome"] == RunOutcome.UNREACHABLE_BY_RULE for r in runs),
            _median(vals("time_to_goal_s", ok)), _median(vals("steps", ok)),
            _mean(vals("chamfer_all_mean_mm", runs)), _median(vals("chamfer_all_median_mm", runs)),
            _mean(vals("ate_rmse_mm", runs)), dict(sorted(causes.items())), sorted(int(r["seed"]) for r in bad),
            {k: v for k, v in runs[0].items() if k.startswith("paper_")}))
    return out


def _cell(v, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def format_summary(summaries: list[PlantSummary]) -> str:
    """Per plant: ours (success k/N, medians, Chamfer, ATE, failure causes) and the paper's."""
    head = ["plant", "", "goal", "success", "median time to goal s", "median actions",
            "Chamfer all mean mm", "Chamfer all median mm", "SLAM ATE mm", "failures (cause: runs)"]
    lines: list[list[str]] = []
    for s in summaries:
        fails = ", ".join(f"{c}: {n}" for c, n in s.causes.items())
        if s.failed_seeds:
            fails += f" (seeds {', '.join(map(str, s.failed_seeds))})"
        lines.append([
            s.plant, "ours", s.goal_kind, f"{s.successes}/{s.runs}", _cell(s.median_time_to_goal_s, "{:.1f}"),
            _cell(s.median_actions, "{:.0f}"), _cell(s.chamfer_all_mean_mm), _cell(s.chamfer_all_median_mm),
            _cell(s.ate_rmse_mm), fails or "-"])
        p = s.paper
        if p.get("paper_goal_spec") is None:
            continue
        reached = p.get("paper_reached")
        lines.append([
            "", "paper", str(p["paper_goal_spec"]), "reached" if reached else "not reached" if reached is False else "-",
            _cell(p.get("paper_time_to_goal_s"), "{:.1f}"), _cell(p.get("paper_steps"), "{:.0f}"),
            _cell(p.get("paper_chamfer_all_mean_mm")), _cell(p.get("paper_chamfer_all_median_mm")),
            _cell(p.get("paper_ate_rmse_mm")), ""])
    return table(lines, head, markdown=True)


def format_runs(rows: list[dict[str, Any]]) -> str:
    """One line per run: what happened and where its report is."""
    head = ["plant", "seed", "attempt", "goal", "outcome", "cause", "actions", "time s", "Chamfer all mean (median) mm",
            "ATE mm", "report"]
    lines: list[list[str]] = []
    for r in rows:
        ch = ("-" if r.get("chamfer_all_mean_mm") is None else
              f"{r['chamfer_all_mean_mm']:.2f} ({r['chamfer_all_median_mm']:.2f})")
        lines.append([
            r["plant"], str(r["seed"]), str(r.get("attempt", 1)), r["goal_kind"], str(r["outcome"]), r.get("cause") or "-",
            str(r["steps"]), _cell(r.get("time_to_goal_s"), "{:.1f}"), ch, _cell(r.get("ate_rmse_mm")),
            r.get("report") or "-"])
    return table(lines, head, markdown=True)
