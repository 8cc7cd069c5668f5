"""``stembot <group> SUBCOMMAND`` parsers: the shape every tool group's ``add_arguments`` shares.

A group given no subcommand prints its help and exits 1 (a usage slip, not a crash), and every
parser keeps its examples' layout (``RawDescriptionHelpFormatter``).
"""

from __future__ import annotations

import argparse
from typing import Any, Callable


def command_group(subparsers: argparse._SubParsersAction, name: str, help: str, description: str,
                  epilog: str | None = None) -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The ``name`` group's parser and its subcommands (``args.<name>_command`` holds the one given)."""
    p = subparsers.add_parser(name, help=help, description=description, epilog=epilog,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])
    return p, sub


def subcommand(sub: argparse._SubParsersAction, name: str, help: str, func: Callable[[Any], Any],
               epilog: str | None = None, description: str | None = None) -> argparse.ArgumentParser:
    """One subcommand of a group, run as ``func(args)``."""
    sp = sub.add_parser(name, help=help, description=description, epilog=epilog,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.set_defaults(func=func)
    return sp
