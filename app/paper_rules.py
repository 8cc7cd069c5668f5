"""Can a mission's goal be reached at all by the paper's own rules? Asked of the planner on the
plant's ground-truth map, before any mission runs.

The live planner answers on a map that is still growing; its "no goal state" may mean "not yet
mapped" or "never". The bench separates the two by asking the same planner (same goal rules,
same step sizes) on the complete map of the plant (``sim.groundtruth.plant_map``):
if no state is a goal there (a point farther than d_goal from every traversable voxel, a target
that no stem point sees within the camera's frustum unoccluded), or none is connected to the
robot's start, the goal is unreachable by rule, and a run on it is not counted as a success
whatever the live planner said.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np


class Verdict(StrEnum):
    """The rule check's outcome (``RuleCheck.verdict``)."""

    REACHABLE = "reachable"
    NO_GOAL_STATE = "no_goal_state"     # no state of the complete map is a goal state
    START_OFF_MAP = "start_off_map"     # the robot's start is not on the complete map
    NO_PATH = "no_path"                 # goal states exist; none is connected to the start


@dataclass(frozen=True)
class RuleCheck:
    """What the planner found on the complete map: ``verdict`` to act on, ``detail`` for people."""

    verdict: Verdict
    goal_states: int = 0
    actions: int = 0                    # length of the plan on the complete map (REACHABLE)
    detail: str = ""

    @property
    def reachable(self) -> bool:
        return self.verdict is Verdict.REACHABLE


@dataclass(frozen=True)
class RuleCheckConfig:
    """The complete map's resolution (the mapper's) and the mission's planner step."""

    resolution_m: float = 0.003
    step_voxels: float = 2.5


class RuleChecker:
    """The paper's rule check for many missions on one plant: the complete map and its planner
    are built once per linear step (``check_goal`` builds them for one mission)."""

    def __init__(self, plant, config: RuleCheckConfig | None = None) -> None:
        from sim.groundtruth import plant_map

        self.plant = plant
        self.config = config or RuleCheckConfig()
        self._clouds = plant_map(plant, self.config.resolution_m).clouds()
        self._planners: dict[float, Any] = {}

    def _planner(self, mission):
        from services.planner.config import PlannerConfig
        from services.planner.planner import Planner
        from sim.missions import planner_step_voxels

        cfg = self.config
        step = planner_step_voxels(mission, cfg.step_voxels)
        if step not in self._planners:
            pc = PlannerConfig()
            pc = dataclasses.replace(
                pc, search=dataclasses.replace(pc.search, delta_l_voxels=step, delta_a_voxels=cfg.step_voxels),
                # the paper's goal condition: candidates where a ray from the target meets the stem
                # (the live planner also takes the stem points within the camera's range of it)
                visibility=dataclasses.replace(pc.visibility, camera_candidates=False, max_view_m=pc.camera.far))
            planner = Planner(pc)
            planner.set_map(*self._clouds, cfg.resolution_m)
            self._planners[step] = planner
        return self._planners[step]

    def check(self, mission) -> RuleCheck:
        """Plan ``mission`` (``sim.missions.Mission``) on the plant's complete ground-truth map. The
        goal set is asked for first, so the planner's move-to-find-goal-states fallback never
        answers: on a complete map there is nothing left to map."""
        from services.planner.errors import PlannerInputError
        from services.planner.planner import StateGoal, VisibilityGoal
        from sim.robot import RobotState, SimRobot

        planner = self._planner(mission)
        body = SimRobot(self.plant, start=RobotState(mission.start_segment, mission.start_s,
                                                     mission.start_angle)).body_pose()
        try:
            start = planner.locate(body[:3, 3], body[:3, 0], body[:3, 2])
        except PlannerInputError as exc:
            return RuleCheck(Verdict.START_OFF_MAP, detail=str(exc))
        point = tuple(float(v) for v in np.asarray(mission.goal, float))
        goal = StateGoal(point) if mission.goal_kind == "state" else VisibilityGoal(point)
        goals, mask, _ = planner.goal_set(goal)
        if not mask.any():
            if mission.goal_kind == "state":
                why = (f"the point is farther than d_goal ({planner.config.search.d_goal * 1000:.0f} mm) "
                       "from every traversable voxel")
            else:
                why = f"no stem point of the complete map sees the target ({len(goals)} candidate states)"
            return RuleCheck(Verdict.NO_GOAL_STATE, 0, detail=why)
        result = planner.plan(start, goal)
        n_goal = int(mask.sum())
        if result.ok:
            return RuleCheck(Verdict.REACHABLE, n_goal, len(result.primitives),
                             f"{len(result.primitives)} actions on the complete map, {n_goal} goal state(s)")
        return RuleCheck(Verdict.NO_PATH, n_goal, detail=result.reason)

    def reachable(self, mission) -> bool:
        """``check(mission).reachable``: the ``accept`` of ``sim.missions.mission_for``."""
        return self.check(mission).reachable


def check_goal(plant, mission, config: RuleCheckConfig | None = None) -> RuleCheck:
    """Can ``mission`` be reached by the paper's rules on ``plant`` (``RuleChecker.check``)?"""
    return RuleChecker(plant, config).check(mission)
