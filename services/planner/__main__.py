"""``python -m services.planner``: the planner service (see node.py for its keys)."""

from __future__ import annotations

import sys

from common.runtime import run_service
from services.planner.config import PlannerConfig
from services.planner.node import build

DESCRIPTION = """Manifold-constrained A* planner with receding-horizon execution.

examples:
  python -m services.planner --connect tcp/127.0.0.1:7447
  python -m services.planner --set search.heuristic=graph --set horizon.map_stale_s=20
"""


def main(argv: list[str] | None = None) -> int:
    return run_service("planner", PlannerConfig, build, argv, DESCRIPTION)


if __name__ == "__main__":
    sys.exit(main())
