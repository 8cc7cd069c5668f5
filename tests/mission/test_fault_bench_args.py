"""The fault bench refuses what it cannot run with one clear error, before any mission starts."""

from __future__ import annotations

import pytest

from app.fault_bench import FaultRun, make_hook, summary_table
from bench.faults import main


@pytest.mark.parametrize("argv", [["--runs", "0"], ["--faults", "bridge"], ["--runs", "2", "--seeds", "1"]])
def test_a_bad_argument_exits_2_with_usage(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and "usage:" in capsys.readouterr().err


def test_an_unknown_fault_names_the_known_ones():
    with pytest.raises(ValueError, match="services, mapper, router"):
        make_hook("bridge")


def test_the_table_counts_first_attempts_and_names_each_failures_first_cause():
    runs = [FaultRun("router", 0, True, True, "goal_reached", actions=40),
            FaultRun("router", 1, False, True, "goal_reached", ["the bridge did not halt the motors on the lost link"])]
    text = summary_table(runs)
    assert "1/2" in text and "seed 1: the bridge did not halt" in text
