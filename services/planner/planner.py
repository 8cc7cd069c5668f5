"""The planner's core: map in, plan out. Pure computation (numpy/scipy), no I/O, no Zenoh.

``Planner.set_map`` takes the traversable and obstacle centroids of one map version, updates
the manifold (n, b) where the map changed and rebuilds the successor tables. ``Planner.plan``
runs A* from a start state to a ``StateGoal`` or ``VisibilityGoal``; the goal set, goal mask and
heuristic are cached per (goal, map version), so a receding-horizon replan is one graph search.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from services.planner.astar import astar, have_compiled, warm_up
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.goals import GoalStates, StateGoal, VisibilityGoal, goal_mask, graph_heuristic, paper_heuristic
from services.planner.graph import PRIMITIVES, StateGraph, node_id, node_parts
from services.planner.manifold import Manifold, UpdateStats
from services.planner.visibility import VoxelIndex, visibility_goals


@dataclass
class PlanResult:
    """What a plan call found. ``status``: "found", "at_goal" or "unreachable"."""

    status: str
    reason: str = ""
    nodes: list[int] = field(default_factory=list)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    headings: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    primitives: list[str] = field(default_factory=list)
    magnitudes: list[float] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)  # per action: LEFT/RIGHT stem radius (m), else 0
    expansions: int = 0
    planning_ms: float = 0.0
    goal_count: int = 0
    engine: str = ""
    goals: GoalStates | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("found", "at_goal")


@dataclass
class MapVersion:
    """One map version, ready to install."""

    manifold: Manifold
    graph: StateGraph
    voxels: VoxelIndex
    stats: UpdateStats
    build_ms: float


class Planner:
    """Manifold + successor tables of the current map, and A* over them."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config or PlannerConfig()
        self.config.validate()
        self.manifold: Manifold | None = None
        self.graph: StateGraph | None = None
        self.voxels: VoxelIndex | None = None
        self.version = 0
        self._goal_cache: dict = {}
        self.last_update: UpdateStats | None = None
        self.last_build_ms = 0.0
        if self.config.search.engine != "python":
            warm_up()

    # -- map ----------------------------------------------------------------------------------
    def build_map(self, traversable: np.ndarray, obstacles: np.ndarray, resolution: float) -> "MapVersion":
        """Everything a map version needs (manifold, successor tables, voxel index), computed from
        the current version without touching it, so a service can build in a worker thread and
        ``install`` under its lock. n and b are recomputed only where the map changed."""
        if not (resolution > 0):
            raise PlannerInputError(f"resolution must be > 0, got {resolution}")
        t0 = time.perf_counter()
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        base = self.manifold
        if base is None or self.graph is None or self.graph.resolution != float(resolution):
            manifold = Manifold(traversable, self.config.manifold)
            stats = UpdateStats(len(manifold), len(manifold), 0, len(manifold), len(manifold))
        else:
            manifold, stats = base.updated(traversable)
        graph = StateGraph(manifold, obstacles, resolution, self.config.search)
        if not have_compiled():
            graph.lists()  # the pure-Python search indexes lists: part of the per-version precompute
        voxels = VoxelIndex(manifold.points, obstacles, resolution)
        return MapVersion(manifold, graph, voxels, stats, (time.perf_counter() - t0) * 1e3)

    def install(self, version: "MapVersion") -> None:
        """Make ``version`` the current map (cheap: a few assignments)."""
        self.manifold, self.graph, self.voxels = version.manifold, version.graph, version.voxels
        self.version += 1
        self._goal_cache.clear()
        self.last_update = version.stats
        self.last_build_ms = version.build_ms

    def set_map(self, traversable: np.ndarray, obstacles: np.ndarray, resolution: float) -> UpdateStats:
        """``build_map`` + ``install``."""
        version = self.build_map(traversable, obstacles, resolution)
        self.install(version)
        return version.stats

    @property
    def resolution(self) -> float:
        return self.graph.resolution if self.graph is not None else 0.0

    def traversable_points(self) -> np.ndarray | None:
        """Centroids of the current map's traversable voxels (None before the first map)."""
        return self.manifold.points if self.manifold is not None else None

    def _require_map(self) -> StateGraph:
        if self.graph is None or len(self.graph) == 0:
            raise PlannerInputError("no traversable map yet")
        return self.graph

    # -- states -------------------------------------------------------------------------------
    def _nearest(self, p: np.ndarray, normal) -> tuple[float, int]:
        """(distance, index) of the nearest traversable centroid to ``p`` whose normal is within
        ``search.max_start_angle_deg`` of ``normal`` (canonical normals point out of the stem,
        so the far side of a thin stem, as near as the robot's own, does not count); any centroid
        when ``normal`` is None. (inf, -1) when none of the 64 nearest faces that way."""
        m = self._require_map().manifold
        angle = self.config.search.max_start_angle_deg
        if normal is None or angle >= 180:
            d, i = m.tree.query(p)
            return float(d), int(i)
        n = np.asarray(normal, dtype=float).reshape(-1)
        if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
            raise PlannerInputError(f"start normal must be 3 finite numbers, not all 0, got {normal!r}")
        n = n / np.linalg.norm(n)
        k = min(64, len(m.points))
        d, i = m.tree.query(p, k=k)
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        ok = m.normals[i] @ n >= np.cos(np.radians(angle)) - 1e-9
        if not ok.any():
            return float("inf"), -1
        j = int(np.argmax(ok))  # the nearest that faces the robot's way (query sorts by distance)
        return float(d[j]), int(i[j])

    def start_offset(self, position, normal=None) -> float:
        """Distance [m] from ``position`` to the nearest traversable centroid (with ``normal``:
        the nearest that faces the same way, see ``search.max_start_angle_deg``); inf: no map."""
        if self.graph is None or len(self.graph) == 0:
            return float("inf")
        return self._nearest(np.asarray(position, dtype=float).reshape(3), normal)[0]

    def locate(self, position, normal=None, heading=None) -> int:
        """The start node for a robot at ``position``: the nearest traversable centroid (with
        ``normal``, the nearest whose normal is within ``search.max_start_angle_deg`` of it).
        Its normal and heading, when known, pick the sign bits (default: canonical n outwards,
        b distal)."""
        graph = self._require_map()
        m = graph.manifold
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise PlannerInputError(f"start position must be 3 finite numbers, got {position!r}")
        dist, i = self._nearest(p, normal)
        limit = self.config.search.max_start_offset
        if dist > limit:
            facing = (f" facing within {self.config.search.max_start_angle_deg:g} deg of the robot's normal"
                      if normal is not None and self.config.search.max_start_angle_deg < 180 else "")
            raise PlannerInputError(f"start {p.round(4).tolist()} is "
                                    + (f"{dist * 1e3:.1f} mm" if np.isfinite(dist) else "far")
                                    + f" from the nearest traversable voxel{facing} (limit {limit * 1e3:.0f} mm): "
                                    "not on the map")
        sn = 1 if normal is None or float(np.dot(normal, m.normals[i])) >= 0 else -1
        sb = 1 if heading is None or float(np.dot(heading, m.headings[i])) >= 0 else -1
        return node_id(int(i), sn, sb)

    def state(self, node: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._require_map().state(node)

    # -- goals --------------------------------------------------------------------------------
    def goal_set(self, goal: StateGoal | VisibilityGoal, near_to=None) -> tuple[GoalStates, np.ndarray, np.ndarray]:
        """(S_goals, goal mask per node, heuristic per node), cached per goal and map version."""
        graph = self._require_map()
        key = (goal, self.version)
        if key in self._goal_cache:
            return self._goal_cache[key]
        cfg = self.config
        if isinstance(goal, StateGoal):
            goals = GoalStates.single(goal)
        elif isinstance(goal, VisibilityGoal):
            m = graph.manifold
            goals, _ = visibility_goals(m.points, m.normals, m.headings, self.voxels, goal.target,
                                        cfg.camera, cfg.visibility, near_to=near_to)
        else:
            raise PlannerInputError(f"unknown goal type {type(goal).__name__}")
        mask = goal_mask(graph, goals, cfg.search.d_goal)
        if cfg.search.heuristic == "graph":
            h = graph_heuristic(graph, mask)
        else:
            h = paper_heuristic(graph, goals, cfg.search.w_theta)
        entry = (goals, mask, h)
        self._goal_cache[key] = entry
        return entry

    # -- planning -----------------------------------------------------------------------------
    def _towards_target(self, start: int, goal: VisibilityGoal) -> PlanResult | None:
        """A plan to the mapped stem point nearest to a target beyond the camera's range from the
        robot, or None: the target is in range (and no stem point sees it: occluded), the robot
        already stands at that point, or it cannot get there on this map."""
        graph = self._require_map()
        points = graph.manifold.points
        target = np.asarray(goal.target, float)
        here = graph.state(start)[0]
        if np.linalg.norm(target - here) <= self.config.visibility.max_range:
            return None  # the robot is in range and no stem point sees it: occluded, not far
        nearest = points[int(np.argmin(np.linalg.norm(points - target, axis=1)))]
        if np.linalg.norm(nearest - here) <= self.config.search.d_goal:
            return None
        result = self.plan(start, StateGoal(tuple(float(v) for v in nearest)))
        if result.status != "found":
            return None
        result.reason = "no stem point sees the target yet: towards the mapped stem nearest to it"
        return result

    def plan(self, start: int, goal: StateGoal | VisibilityGoal, near_to=None) -> PlanResult:
        """A* from node ``start`` to ``goal``. Never raises for an unreachable goal: says so."""
        t0 = time.perf_counter()
        graph = self._require_map()
        if not (0 <= start < len(graph)):
            raise PlannerInputError(f"start node {start} is not a node of the current map")
        goals, mask, h = self.goal_set(goal, near_to=near_to)
        if len(goals) == 0 and isinstance(goal, VisibilityGoal) and self.config.visibility.approach_target:
            approach = self._towards_target(start, goal)
            if approach is not None:
                return approach
        if len(goals) == 0:
            return PlanResult("unreachable", reason="no goal state: no stem point sees the target"
                              if isinstance(goal, VisibilityGoal) else "empty goal set",
                              planning_ms=(time.perf_counter() - t0) * 1e3, goals=goals)
        if not mask.any():
            return PlanResult("unreachable", reason=f"no traversable state within d_goal of any of the "
                              f"{len(goals)} goal state(s)", goal_count=len(goals),
                              planning_ms=(time.perf_counter() - t0) * 1e3, goals=goals)
        s = self.config.search
        res = astar(graph, start, mask, h, s.weight, s.max_expansions, s.engine)
        ms = (time.perf_counter() - t0) * 1e3
        if not res.found:
            return PlanResult("unreachable", reason=res.reason, expansions=res.expansions, planning_ms=ms,
                              goal_count=len(goals), goals=goals)
        states = [graph.state(v) for v in res.nodes]
        mags = [graph.magnitude_of(u, a) for u, a in zip(res.nodes[:-1], res.primitives)]
        radii = [graph.radius_of(u, a) for u, a in zip(res.nodes[:-1], res.primitives)]
        return PlanResult("found" if res.primitives else "at_goal", nodes=res.nodes,
                          points=np.array([s_[0] for s_ in states]), normals=np.array([s_[1] for s_ in states]),
                          headings=np.array([s_[2] for s_ in states]),
                          primitives=[PRIMITIVES[a] for a in res.primitives], magnitudes=mags, radii=radii,
                          expansions=res.expansions, planning_ms=ms, goal_count=len(goals), goals=goals,
                          engine=res.engine)


__all__ = ["Planner", "PlanResult", "StateGoal", "VisibilityGoal", "node_parts"]
