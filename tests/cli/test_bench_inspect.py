"""`stembot bench inspect` and `stembot demo --inspect`: the command line parses into the app's
configs (the bench's logic is app/inspect_bench.py), and the tables show every run and the target."""

from __future__ import annotations

import subprocess
import sys

from app.inspect_bench import RunRow, format_tables
from app.inspect_figures import CurvePoint, InspectionFigures
from cli.main import build_parser


def test_bench_inspect_is_a_subcommand_of_bench_beside_paper():
    args = build_parser("bench").parse_args(["bench", "inspect", "--plants", "tomato", "olea", "--runs", "2",
                                             "--budget", "60", "--strategies", "baseline"])
    assert args.plants == ["tomato", "olea"] and args.runs == 2 and args.budget == 60.0
    assert args.strategies == ["baseline"] and args.func.__name__ == "cmd_inspect"
    paper = build_parser("bench").parse_args(["bench", "paper", "--runs", "3"])
    assert paper.func.__name__ == "cmd_paper"


def test_demo_inspect_options_and_a_bad_strategy_exits_2():
    args = build_parser("demo").parse_args(["demo", "--inspect", "--plant", "tomato", "--pests", "1.5",
                                            "--region", "-0.1", "-0.1", "0", "0.1", "0.1", "0.3", "--budget", "30"])
    assert args.inspect and args.pests == 1.5 and args.region == [-0.1, -0.1, 0.0, 0.1, 0.1, 0.3]
    assert args.strategy == "planner" and args.budget == 30.0
    out = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--inspect", "--strategy", "wander"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "wander" in out.stderr


def test_the_tables_show_each_run_and_the_target_line():
    def figs(r: float) -> InspectionFigures:
        return InspectionFigures([1, 2, 3], [1, 2], {1}, [], [], r, r, 1.0,
                                 [CurvePoint(20.0, r / 2, r / 2, 1.0, 1), CurvePoint(100.0, r, r, 1.0, 2)],
                                 {"stem": (1, 10), "leaf_underside": (5, 20)})
    rows = [RunRow("ficus", 0, "planner", "no_goal_state", 100.0, 40, figs(1.0)),
            RunRow("ficus", 0, "baseline", "budget_exhausted", 120.0, 90, figs(0.5)),
            RunRow("olea", 0, "planner", "stack_not_up", 0.0, 0, None, "the stack did not come up")]
    text = format_tables(rows)
    assert "ficus" in text and "stack_not_up" in text and "baseline_60_window_s" in text
    assert "0.25" in text  # leaf-underside coverage 5/20
