"""Planner fixtures (helpers live in planner_fixtures.py, importable from the tests)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from planner_fixtures import gt_map  # noqa: E402


@pytest.fixture(scope="session")
def junction():
    """The 90-degree junction bench at 2 mm: (plant, traversable, obstacles)."""
    return gt_map("bench_junction90")
