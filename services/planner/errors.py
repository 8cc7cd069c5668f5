"""The planner's typed errors: bad input to the core raises ``PlannerInputError`` and nothing else."""

from __future__ import annotations

from common.errors import StembotError


class PlannerInputError(StembotError, ValueError):
    """Input the planner cannot use: malformed arrays, a start off the map, an empty map."""
