"""The paper's four experiments as simulator missions: where the robot starts, what it must reach.

The paper's goal coordinates (Table "Parameter configurations") are in its own frame and units,
which the text does not define; they cannot be placed on our plants literally. What they say is
kept: Dracaena and Ficus get a *point* goal on the main stem well above the start and part way
round it (the paper's goals have a lateral offset, so the robot must yaw as well as climb), Olea
and Monstera a *visibility* goal: a point in the canopy to be observed. Each goal is computed
from the plant's own skeleton, so it lies on (or, for visibility, near) the simulated plant.
Per-plant parameters are the paper's: d_ToF and the linear step (as given, in mm; our planner's
steps are set in voxels, see docs/planner.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.errors import SimError
from sim.plant import Plant


@dataclass(frozen=True)
class PaperRow:
    """What the paper reports for one specimen (for the side-by-side table)."""

    goal_spec: str
    goal_location: tuple[float, float, float]
    d_tof_mm: float
    delta_l_mm: float
    chamfer_mm: str  # the paper's Chamfer figure for this kind of plant


PAPER = {
    "dracaena": PaperRow("point", (-0.1, 0.3, 1.5), 21.0, 0.1, "3.85 (artificial, mean)"),
    "olea": PaperRow("visibility", (0.0, 1.0, 3.0), 20.0, 0.1, "3.85 (artificial, mean)"),
    "monstera": PaperRow("visibility", (0.0, 0.0, 2.5), 16.0, 0.1, "13.36 (live, mean)"),
    "ficus": PaperRow("point", (1.0, 1.0, 2.3), 21.0, 0.2, "13.36 (live, mean)"),
}


@dataclass(frozen=True)
class Mission:
    """One mission on one plant, in the simulator's world frame (metres)."""

    plant: str
    goal_kind: str                      # "state" or "visibility"
    goal: np.ndarray                    # goal point (state) or target to observe (visibility)
    start_segment: int = 0
    start_s: float = 0.04
    start_angle: float = 0.0
    d_tof_m: float = 0.020
    climb_m: float = 0.0                # arc length from start to goal along the stem (state goals)
    paper: PaperRow | None = None
    notes: str = ""
    extra: dict = field(default_factory=dict)

    def describe(self) -> str:
        g = ", ".join(f"{v:+.3f}" for v in self.goal)
        return f"{self.plant}: {self.goal_kind} goal ({g}) m, start s={self.start_s:.3f} m on segment {self.start_segment}"


def _surface_point(plant: Plant, segment: int, s: float, angle: float) -> np.ndarray:
    e, p, _, r = plant.skeleton[segment].radial(s, angle)
    return p + r * e


def _below_first_leaf_or_branch(plant: Plant, segment: int, margin: float) -> float:
    """Arc length on ``segment`` below its first junction, leaving ``margin`` (the robot body)."""
    seg = plant.skeleton[segment]
    limit = seg.length - margin
    for child in plant.skeleton.children(segment):
        limit = min(limit, plant.skeleton[child].parent_s - margin)
    return max(limit, 0.05)


def mission_for(plant: Plant, *, climb_m: float | None = None, yaw_rad: float = np.pi / 2) -> Mission:
    """The paper's mission for a preset (or a plain climb on any other plant)."""
    if plant.skeleton is None:
        raise SimError(f"plant {plant.name!r} has no skeleton: a mission needs stem axes")
    name = plant.name
    paper = PAPER.get(name)
    d_tof = (paper.d_tof_mm / 1000.0) if paper else 0.020
    start_s = 0.04
    top = _below_first_leaf_or_branch(plant, 0, margin=0.06)
    if paper is None or paper.goal_spec == "point":
        # the paper's point goals are high on the main stem and off to one side of the start
        climb = climb_m if climb_m is not None else min(0.30, top - start_s)
        s_goal = start_s + max(climb, 0.02)
        goal = _surface_point(plant, 0, s_goal, yaw_rad)
        return Mission(name, "state", goal, 0, start_s, 0.0, d_tof, s_goal - start_s, paper,
                       "point on the main stem, a quarter turn round from the start")
    # visibility: a point just off the main stem, beyond where the robot can stand, to be seen
    s_t = min(top + 0.03, plant.skeleton[0].length - 0.01)
    e, p, _, r = plant.skeleton[0].radial(s_t, yaw_rad)
    target = p + (r + 0.03) * e
    return Mission(name, "visibility", target, 0, start_s, 0.0, d_tof, 0.0, paper,
                   "a point in the canopy beside the main stem, to be observed")
