"""The planner's core: map in, plan out. Pure computation (numpy/scipy), no I/O, no Zenoh.

``Planner.set_map`` takes the traversable and obstacle centroids of one map version, updates
the manifold (n, b) where the map changed and rebuilds the successor tables. ``Planner.plan``
runs A* from a start state to a ``StateGoal`` or ``VisibilityGoal``; the goal set, goal mask and
heuristic are cached per (goal, map version), so a receding-horizon replan is one graph search.
``Planner.explore`` answers a failed plan with a path towards where goal states may appear
(``explore.py``). Outcomes are typed: ``PlanStatus`` and a ``PlannerCause``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from common.messages import PlannerCause
from services.planner.astar import astar, have_compiled, warm_up
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.explore import ExploreChoice, explore, forward_matrix, point_score, visibility_score
from services.planner.goals import GoalStates, StateGoal, VisibilityGoal, goal_mask, graph_heuristic, paper_heuristic
from services.planner.graph import PRIMITIVES, StateGraph, node_id, node_parts
from services.planner.manifold import Manifold, UpdateStats
from services.planner.progress import Ban
from services.planner.visibility import VoxelIndex, visibility_goals


class PlanStatus(StrEnum):
    """What a plan call found (a ``str``, so ``status == "found"`` reads as before)."""

    FOUND = "found"
    AT_GOAL = "at_goal"
    UNREACHABLE = "unreachable"


@dataclass
class PlanResult:
    """What a plan call found: ``status`` and the typed ``cause`` (EXECUTING for a plan to a goal
    state, EXPLORING for one towards where goal states may appear, GOAL_REACHED, or why not:
    NOT_YET_MAPPED, NO_PATH). ``reason`` is text for logs."""

    status: PlanStatus
    reason: str = ""
    cause: PlannerCause = PlannerCause.NONE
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
    explored: ExploreChoice | None = None  # set when the plan explores (cause EXPLORING)

    @property
    def ok(self) -> bool:
        return self.status in (PlanStatus.FOUND, PlanStatus.AT_GOAL)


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
    def _nearest(self, p: np.ndarray, normal, heading=None) -> tuple[float, int]:
        """(distance, index) of the nearest traversable centroid to ``p`` whose normal is within
        ``search.max_start_angle_deg`` of ``normal`` (canonical normals point out of the stem,
        so the far side of a thin stem, as near as the robot's own, does not count); with
        ``heading``, the nearest of those whose axis is also within ``search.max_start_heading_deg``
        of it (either sign: a ragged edge's axis points anywhere) when one lies within
        ``search.max_start_offset``, else the nearest by the normal alone (the body's chord on a
        tight bend is ~45 degrees off the axis there too); any centroid when neither is given or
        checked. (inf, -1) when none of the 64 nearest qualifies."""
        m = self._require_map().manifold
        s = self.config.search
        angle, turn = s.max_start_angle_deg, s.max_start_heading_deg
        use_n, use_b = normal is not None and angle < 180, heading is not None and turn < 180
        if not (use_n or use_b):
            d, i = m.tree.query(p)
            return float(d), int(i)
        k = min(64, len(m.points))
        d, i = m.tree.query(p, k=k)
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        ok = np.ones(len(i), bool)
        if use_n:
            ok &= m.normals[i] @ _unit_or_raise(normal, "normal") >= np.cos(np.radians(angle)) - 1e-9
        if use_b:  # preferred, not required: on a tight bend the body's chord is as far off the axis
            along = ok & (np.abs(m.headings[i] @ _unit_or_raise(heading, "heading")) >= np.cos(np.radians(turn)) - 1e-9)
            if (along & (d <= s.max_start_offset)).any():
                ok = along
        if not ok.any():
            return float("inf"), -1
        j = int(np.argmax(ok))  # the nearest that faces the robot's way (query sorts by distance)
        return float(d[j]), int(i[j])

    def start_offset(self, position, normal=None, heading=None) -> float:
        """Distance [m] from ``position`` to the nearest traversable centroid (with ``normal``
        and ``heading``: the nearest the robot can stand on that way, see ``_nearest``); inf: no map."""
        if self.graph is None or len(self.graph) == 0:
            return float("inf")
        return self._nearest(np.asarray(position, dtype=float).reshape(3), normal, heading)[0]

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
        dist, i = self._nearest(p, normal, heading)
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
    def succ_table(self, bans: tuple[Ban, ...] | list[Ban] = ()) -> np.ndarray | None:
        """The successor table with the banned primitives removed near their points (None: no
        ban touches this map, use the graph's own)."""
        graph = self._require_map()
        if not bans:
            return None
        succ = graph.node_succ.copy()
        tree = graph.manifold.tree
        touched = False
        for ban in bans:
            idx = np.asarray(tree.query_ball_point(np.asarray(ban.point, float), ban.radius_m), dtype=np.int64)
            if len(idx):
                a = PRIMITIVES.index(ban.primitive)
                cos = (graph.manifold.normals[idx] @ np.asarray(ban.normal, float) if ban.normal is not None
                       else None)
                limit = math.cos(math.radians(ban.max_angle_deg))
                for bits in range(4):
                    rows = idx
                    if cos is not None:  # sign bit 2: the node's normal is the canonical one flipped
                        rows = idx[(-cos if bits & 2 else cos) >= limit]
                    succ[4 * rows + bits, a] = -1
                    touched = touched or len(rows) > 0
        return succ if touched else None

    def plan(self, start: int, goal: StateGoal | VisibilityGoal, near_to=None,
             bans: tuple[Ban, ...] | list[Ban] = ()) -> PlanResult:
        """A* from node ``start`` to ``goal``. Never raises for an unreachable goal: says so.
        ``bans``: primitives the robot was seen not to move with, near where it was."""
        t0 = time.perf_counter()
        graph = self._require_map()
        if not (0 <= start < len(graph)):
            raise PlannerInputError(f"start node {start} is not a node of the current map")
        goals, mask, h = self.goal_set(goal, near_to=near_to)
        if len(goals) == 0:
            return PlanResult(PlanStatus.UNREACHABLE, cause=PlannerCause.NOT_YET_MAPPED,
                              reason="no goal state: no stem point sees the target",
                              planning_ms=(time.perf_counter() - t0) * 1e3, goals=goals)
        if not mask.any():
            return PlanResult(PlanStatus.UNREACHABLE, cause=PlannerCause.NOT_YET_MAPPED,
                              reason=f"no traversable state within d_goal of any of the {len(goals)} goal state(s)",
                              goal_count=len(goals), planning_ms=(time.perf_counter() - t0) * 1e3, goals=goals)
        s = self.config.search
        res = astar(graph, start, mask, h, s.weight, s.max_expansions, s.engine, succ=self.succ_table(bans))
        ms = (time.perf_counter() - t0) * 1e3
        if not res.found:
            return PlanResult(PlanStatus.UNREACHABLE, reason=res.reason, cause=res.cause, expansions=res.expansions,
                              planning_ms=ms, goal_count=len(goals), goals=goals)
        out = self._result(res.nodes, res.primitives, PlanStatus.FOUND if res.primitives else PlanStatus.AT_GOAL,
                           PlannerCause.EXECUTING if res.primitives else PlannerCause.GOAL_REACHED)
        out.expansions, out.planning_ms, out.goal_count, out.goals, out.engine = (res.expansions, ms, len(goals),
                                                                                 goals, res.engine)
        return out

    def explore(self, start: int, goal: StateGoal | VisibilityGoal, failed: PlanResult,
                bans: tuple[Ban, ...] | list[Ban] = (), keep=None) -> PlanResult | None:
        """After ``failed`` (no goal state on the map, or none reachable): a plan to the reachable
        mapped state that scores best for ``goal`` (``services/planner/explore.py``), cause
        EXPLORING; None when no reachable state beats the robot's own. ``keep``: the previous
        exploring target (hysteresis)."""
        t0 = time.perf_counter()
        graph = self._require_map()
        cfg = self.config
        cut_off = failed.cause == PlannerCause.NO_PATH and failed.goals is not None and len(failed.goals) > 0
        # The camera maps what it looks at, 7-50 cm ahead: the robot goes where its camera sees
        # the place the map lacks, not onto it (standing on an unmapped point, nothing maps it).
        m = graph.manifold
        if cut_off:
            assert failed.goals is not None
            here = graph.state(start)[0]
            look_at = failed.goals.points[int(np.argmin(np.linalg.norm(failed.goals.points - here, axis=1)))]
            surface: np.ndarray | None = m.normals[int(m.tree.query(look_at)[1])]
            what = f"to look at the nearest of the {len(failed.goals)} goal states cut off"
        elif isinstance(goal, VisibilityGoal):
            look_at, surface, what = np.asarray(goal.target, float), None, "towards a view of the target"
        else:
            look_at, surface, what = None, None, "towards the goal's unmapped stem"
        scorer = (point_score(goal.point) if look_at is None else
                  visibility_score(look_at, cfg.camera, cfg.explore, self.voxels, cfg.visibility, surface))
        key = ("explore", self.version, tuple(bans))
        if key not in self._goal_cache:  # per map version and bans: the graph as a sparse matrix
            succ = self.succ_table(bans)
            self._goal_cache[key] = (succ, forward_matrix(graph, succ))
        succ, matrix = self._goal_cache[key]
        choice = explore(graph, start, scorer, cfg.explore, succ=succ, keep=keep, matrix=matrix)
        if choice is None:
            return None
        out = self._result(choice.nodes, choice.primitives, PlanStatus.FOUND, PlannerCause.EXPLORING)
        out.planning_ms = (time.perf_counter() - t0) * 1e3
        out.reason = (f"explore {what} ({failed.reason}): score {choice.start_score * 1e3:.0f} -> "
                      f"{choice.score * 1e3:.0f} mm over {len(choice.primitives)} actions")
        out.explored, out.goals, out.goal_count = choice, failed.goals, failed.goal_count
        return out

    def _result(self, nodes: list[int], prims: list[int], status: PlanStatus, cause: PlannerCause) -> PlanResult:
        graph = self._require_map()
        states = [graph.state(v) for v in nodes]
        mags = [graph.magnitude_of(u, a) for u, a in zip(nodes[:-1], prims)]
        radii = [graph.radius_of(u, a) for u, a in zip(nodes[:-1], prims)]
        return PlanResult(status, cause=cause, nodes=list(nodes), points=np.array([s_[0] for s_ in states]),
                          normals=np.array([s_[1] for s_ in states]), headings=np.array([s_[2] for s_ in states]),
                          primitives=[PRIMITIVES[a] for a in prims], magnitudes=mags, radii=radii)


__all__ = ["Planner", "PlanResult", "PlanStatus", "StateGoal", "VisibilityGoal", "node_parts"]


def _unit_or_raise(v, what: str) -> np.ndarray:
    """``v`` as a unit 3-vector; ``PlannerInputError`` naming the start's ``what`` otherwise."""
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-9:
        raise PlannerInputError(f"start {what} must be 3 finite numbers, not all 0, got {v!r}")
    return a / np.linalg.norm(a)
