"""``cli.groups``: a tool group's parser runs the subcommand given, or prints its help and exits 1."""

from __future__ import annotations

import argparse

from cli.groups import command_group, subcommand


def _parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="stembot")
    _, sub = command_group(top.add_subparsers(dest="command"), "demo", "a demo group", "Demo tools.",
                           "examples:\n  stembot demo run --n 3")
    run = subcommand(sub, "run", "run the demo", lambda args: args.n * 2, description="Run it.")
    run.add_argument("--n", type=int, default=1)
    return top


def test_a_subcommand_runs_its_function_with_the_parsed_arguments():
    args = _parser().parse_args(["demo", "run", "--n", "3"])
    assert args.demo_command == "run"
    assert args.func(args) == 6


def test_a_group_without_a_subcommand_prints_its_help_and_returns_1(capsys):
    args = _parser().parse_args(["demo"])
    assert args.func(args) == 1
    out = capsys.readouterr().out
    assert "Demo tools." in out and "run" in out and "stembot demo run --n 3" in out


def test_the_examples_keep_their_layout(capsys):
    _parser().parse_args(["demo"]).func(None)
    assert "examples:\n  stembot demo run --n 3" in capsys.readouterr().out
