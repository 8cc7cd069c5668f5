"""Inspection goals: see the stem and leaf-underside surface close enough, by the planner's own choice of views.

Each replan (receding horizon, as for point goals):

1. the measured camera pose books what it sees (``inspect_coverage.CoverageBook``); coverage at
   the goal's target stops the goal (``COVERAGE_REACHED``), and so does its time budget
   (``BUDGET_EXHAUSTED``, checked by the horizon);
2. a view is chosen by expected information gain: every state within ``radius_m`` of path length
   (one Dijkstra over the state graph the point goals use: climbing, turning, junctions, bans) is
   a candidate; its camera (the mount as learnt from measured poses: tilt and position) scores the
   expected gain on the target surfels still unseen or uncertain (``inspect_view``: each one's
   probability that a pest on it is still unfound, times the view's probability of finding it),
   and the utility is gain / (path length + ``cost_offset_m``): the most gain per cost;
3. the first action of the Dijkstra path to it is sent. The chosen view is kept while the map
   version is the same and its gain holds (``reselect_fraction``); then only the path is
   replanned. States the robot has stood on are not candidates again (what they see was booked
   from the measured pose; a prediction the real pose did not bear out must not hold the robot).

No reachable view with ``min_gain`` of expected gain: the inspection explores (``explore_view``):
a step towards a state whose camera is where no booked camera has been, preferring one that
looks at open surface mapped from afar, so the map grows there and views gain again. Only a
reachable plant whose every camera position is booked stops, ``NO_GOAL_STATE``. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from common.messages import PlannerCause
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.explore import forward_matrix, route_to
from services.planner.frames import camera_poses, state_camera, state_transform
from services.planner.graph import PRIMITIVES, StateGraph
from services.planner.inspect_coverage import Coverage, CoverageBook
from services.planner.inspect_surface import STEM, Occupancy, Region, Surfels, target_surfels
from services.planner.inspect_view import seen_views
from services.planner.planner import PlanResult, PlanStatus


@dataclass(frozen=True)
class InspectGoal:
    """See the target surface inside ``region`` (None: the whole plant) until ``coverage_target``
    of it is seen or ``budget_s`` have passed (None: ``InspectConfig``'s defaults)."""

    region: Region | None = None
    coverage_target: float | None = None
    budget_s: float | None = None

    def __post_init__(self) -> None:
        if self.region is not None and not isinstance(self.region, Region):
            object.__setattr__(self, "region", Region.from_box(self.region))
        if self.coverage_target is not None and not (0 < self.coverage_target <= 1):
            raise PlannerInputError(f"inspection coverage target must be within (0, 1], got {self.coverage_target}")
        if self.budget_s is not None and not (self.budget_s > 0 and math.isfinite(self.budget_s)):
            raise PlannerInputError(f"inspection time budget must be a positive number of seconds, got {self.budget_s}")


@dataclass
class InspectChoice:
    """The view to go to: the path (nodes, primitive indices), its expected gain (surfels found
    for certain) and utility."""

    nodes: list[int]
    primitives: list[int]
    gain: float
    utility: float
    candidates: int
    kept: bool = False
    exploring: bool = False  # no view gains: a step towards where the camera has not been


@dataclass
class _Target:
    version: int
    node: int
    gain0: float


@dataclass
class _MapView:
    """Per map version: the target surfels, occupancy for ray casting, the graph as a matrix."""

    version: int
    surfels: Surfels
    occupancy: Occupancy
    tree: cKDTree | None
    matrices: dict = field(default_factory=dict)


class Inspector:
    """One inspection goal's state: its coverage book, its chosen view, the states stood on."""

    def __init__(self, goal: InspectGoal, config: PlannerConfig, started_ns: int = 0) -> None:
        self.goal, self.config, self.cfg = goal, config, config.inspect
        self.started_ns = int(started_ns)  # the time budget runs from here
        self.book = CoverageBook()
        self._map: _MapView | None = None
        self._target: _Target | None = None
        self._visited: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._last_obs: np.ndarray | None = None
        self._cams: list[np.ndarray] = []  # booked camera positions: exploring goes elsewhere
        self._tilts: list[float] = []  # measured camera tilt about the state's y axis minus the mount's (rad)
        self._offsets: list[np.ndarray] = []  # measured camera position in the located state's frame

    @classmethod
    def for_goal(cls, goal, config: PlannerConfig, previous: "Inspector | None", now_ns: int) -> "Inspector | None":
        """The inspector of a goal just set (None: not an inspection). The same inspection re-sent
        under its id (the supervisor's resume after a stop, an operator's repeat) goes on with
        ``previous``: what was seen stays seen and the time budget keeps running, so re-sends
        neither look at the same leaves again nor extend the budget."""
        if not isinstance(goal, InspectGoal):
            return None
        if previous is not None and previous.goal == goal:
            return previous
        return cls(goal, config, now_ns)

    @property
    def coverage_target(self) -> float:
        return self.goal.coverage_target if self.goal.coverage_target is not None else self.cfg.coverage_target

    @property
    def budget_s(self) -> float:
        return self.goal.budget_s if self.goal.budget_s is not None else self.cfg.budget_s

    # -- the map ------------------------------------------------------------------------------
    def map_view(self, planner) -> _MapView:
        """Surfels and occupancy of the planner's current map version (built once per version)."""
        if self._map is None or self._map.version != planner.version:
            graph = _graph(planner)
            m = graph.manifold
            obs = graph.obstacle_tree.data if graph.obstacle_tree is not None else np.zeros((0, 3))
            surf = target_surfels(m.points, m.normals, obs, graph.resolution, self.cfg, self.goal.region)
            occ = Occupancy(np.concatenate([m.points, np.asarray(obs, float).reshape(-1, 3)]), graph.resolution,
                            self.cfg.max_grid_cells)
            self._map = _MapView(planner.version, surf, occ, cKDTree(surf.points) if len(surf) else None)
        return self._map

    # -- coverage -----------------------------------------------------------------------------
    def observe(self, planner, T_world_camera: np.ndarray, force: bool = False) -> int:
        """Book what the measured camera pose sees (skipped while it has not moved
        ``observe_move_m`` / turned ``observe_turn_deg`` since the last booked one)."""
        T = np.asarray(T_world_camera, float)
        if not force and self._last_obs is not None:
            moved = np.linalg.norm(T[:3, 3] - self._last_obs[:3, 3])
            cos = (np.trace(self._last_obs[:3, :3].T @ T[:3, :3]) - 1) / 2
            turned = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
            if moved < self.cfg.observe_move_m and turned < self.cfg.observe_turn_deg:
                return 0
        mv = self.map_view(planner)
        self._last_obs = T
        self._cams.append(T[:3, 3].copy())
        return self.book.observe(T, mv.surfels, mv.occupancy, self.config.camera, self.cfg, mv.tree)

    def coverage(self, planner) -> Coverage:
        return self.book.coverage(self.map_view(planner).surfels)

    def learn_tilt(self, planner, node: int, T_world_camera: np.ndarray) -> float:
        """Compare the measured camera pose with the mount's on the state the robot was located
        on. The body pitch the ToF hold keeps (0.2-0.3 rad outwards in the simulator) tilts the
        camera about the state's y axis, which the fixed mount ignores, and the state located
        from a pose read with the fixed mount lies 1-2 cm along the stem from the contact point:
        predicted views use the median tilt and the median camera position in the located
        state's frame over the last ``tilt_window`` poses, i.e. where the camera is when the
        robot is located on a state. Returns the tilt."""
        rel = np.linalg.inv(state_transform(*planner.state(node))) @ np.asarray(T_world_camera, float)
        z_meas, z_model = rel[:3, 2], state_camera(self.config.camera)[:3, 2]
        d = math.atan2(z_meas[2], z_meas[0]) - math.atan2(z_model[2], z_model[0])
        d = (d + math.pi) % (2 * math.pi) - math.pi
        if abs(d) <= self.cfg.max_tilt_rad:  # beyond it the located state is wrong, not the pitch
            self._tilts = (self._tilts + [d])[-self.cfg.tilt_window:]
            self._offsets = (self._offsets + [rel[:3, 3].copy()])[-self.cfg.tilt_window:]
        return self.tilt

    @property
    def _heading_slope(self) -> float:
        """Widening per metre of the own-stem cone: the map's heading error, taken as large as its
        normal error on a thin stem (``view_roll_deg``)."""
        return math.tan(math.radians(self.cfg.view_roll_deg))

    @property
    def tilt(self) -> float:
        """The camera's tilt (rad, positive: away from the stem) over the mount, from measured poses."""
        return float(np.median(self._tilts)) if self._tilts else 0.0

    def mount(self) -> np.ndarray:
        """T_state_camera for predicted views: the mount turned by ``tilt`` about the contact
        point, at the median measured camera position (the mount's own before any pose)."""
        c, s = math.cos(self.tilt), math.sin(self.tilt)
        R = np.eye(4)
        R[0, 0], R[0, 2], R[2, 0], R[2, 2] = c, -s, s, c  # turns the optical axis from b towards n
        M = R @ state_camera(self.config.camera)
        if self._offsets:
            M[:3, 3] = np.median(np.array(self._offsets), axis=0)
        return M

    def camera_poses(self, p: np.ndarray, n: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Predicted T_world_camera (K, 4, 4) of states given as rows of p, n, b."""
        base = camera_poses(p, n, b, self.config.camera)
        return base @ (np.linalg.inv(state_camera(self.config.camera)) @ self.mount())

    def stood_on(self, p, n, b) -> None:
        """The robot stood on this state (measured): it is no candidate view any more."""
        self._visited.append((np.asarray(p, float), np.asarray(n, float), np.asarray(b, float)))

    # -- views --------------------------------------------------------------------------------
    def next_view(self, planner, start: int, bans=()) -> InspectChoice | None:
        """The path to the view with the most expected gain per cost within ``radius_m`` of path,
        else anywhere on the reachable graph, else an exploring step (``explore_view``); None
        only when the reachable plant is exhausted. Near views first: a far one passes nothing
        new on its way (the camera looks along the stem it has just seen), so walking to it is
        mostly lost time."""
        choice = self._view_within(planner, start, bans, self.cfg.radius_m)
        if choice is None:
            choice = self._view_within(planner, start, bans, np.inf)
        if choice is None:
            choice = self.explore_view(planner, start, bans)
        return choice

    def explore_view(self, planner, start: int, bans=()) -> InspectChoice | None:
        """No reachable view gains: go where the camera has not been, so the map grows there.

        Candidates are reachable states whose predicted camera lies beyond ``explore_novel_m`` of
        every booked camera position (climbing, turning round the stem, crossing junctions: the
        same state graph). Among them, the most open surface in view within ``explore_range_m``
        per cost (going nearer to a leaf mapped from afar brings it into the pest range), else
        the nearest by path (the map ends ahead of the camera: moving extends it). None: every
        reachable camera position is booked, the reachable plant is exhausted; also when every
        mapped target surfel is seen for sure (the coverage is then complete: nothing to explore for)."""
        graph = _graph(planner)
        mv = self.map_view(planner)
        if not (self.book.uncertainty(mv.surfels) >= self.cfg.min_uncertainty).any():
            return None
        table, matrix = self._matrices(planner, graph, mv, bans)
        dist, pred = scipy.sparse.csgraph.dijkstra(matrix, directed=True, indices=int(start),
                                                   return_predecessors=True)
        nodes = self._candidates(graph, dist, start, limit=None)
        if not len(nodes):
            return None
        p, n, b = _states(graph, nodes)
        cams = self.camera_poses(p, n, b)
        if self._cams:
            far, _ = cKDTree(np.array(self._cams)).query(cams[:, :3, 3])
            novel = far > self.cfg.explore_novel_m
            nodes, cams, p, b = nodes[novel], cams[novel], p[novel], b[novel]
        if not len(nodes):
            return None
        order = np.argsort(dist[nodes], kind="stable")[: self.cfg.max_explore_candidates]
        nodes, cams, p, b = nodes[order], cams[order], p[order], b[order]
        gains = self._look_at(cams, mv, p, b)
        if gains.max() >= self.cfg.min_gain:
            util = gains / (dist[nodes] + self.cfg.cost_offset_m)
            best = int(np.argmax(util))
            gain, utility = float(gains[best]), float(util[best])
        else:
            best, gain, utility = 0, 0.0, 0.0
        self._target = None
        choice = self._choice(graph, table, pred, start, int(nodes[best]), gain, utility, len(nodes))
        choice.exploring = True
        return choice

    def _look_at(self, cams: np.ndarray, mv: _MapView, p: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per camera (of the state p, b): the open surface (uncertainty-weighted, pooled per
        ``explore_cell_m``) in its view and facing it within ``explore_range_m``, less the stem
        it stands on (going along that stem never brings it into view); no occlusion test."""
        residual = self.book.uncertainty(mv.surfels)
        open_ = residual >= self.cfg.min_uncertainty
        if not open_.any():
            return np.zeros(len(cams))
        s, w = mv.surfels.subset(open_), residual[open_]
        cell = np.floor(s.points / self.cfg.explore_cell_m).astype(np.int64)
        _, first, inverse = np.unique(cell, axis=0, return_index=True, return_inverse=True)
        weight = np.bincount(inverse.reshape(-1), weights=w, minlength=len(first))
        pts, nrm = s.points[first], s.normals[first]
        cam, surf, _ = seen_views(cams, pts, nrm, None, self.config.camera, self.cfg,
                                  max_range_m=self.cfg.explore_range_m)
        pooled = Surfels(pts, nrm, s.kind[first], s.codes[first])
        w = np.where(_on_own_stem(pooled, surf, p[cam], b[cam], self.cfg.own_stem_m, self._heading_slope), 0.0,
                     weight[surf])
        return np.bincount(cam, weights=w, minlength=len(cams)).astype(float)

    def _matrices(self, planner, graph: StateGraph, mv: _MapView, bans) -> tuple[np.ndarray, object]:
        """The successor table and its sparse matrix for these bans, once per map version."""
        key = tuple(bans)
        if key not in mv.matrices:
            succ = planner.succ_table(bans)
            mv.matrices[key] = (graph.node_succ if succ is None else succ, forward_matrix(graph, succ))
        return mv.matrices[key]

    def _view_within(self, planner, start: int, bans, limit: float) -> InspectChoice | None:
        """``next_view`` over the states within ``limit`` of path length."""
        graph = _graph(planner)
        mv = self.map_view(planner)
        table, matrix = self._matrices(planner, graph, mv, bans)
        dist, pred = scipy.sparse.csgraph.dijkstra(matrix, directed=True, indices=int(start),
                                                   return_predecessors=True, limit=limit)
        residual = self.book.uncertainty(mv.surfels)
        open_ = residual >= self.cfg.min_uncertainty
        unseen, weights = mv.surfels.subset(open_), residual[open_]  # unseen or still uncertain
        if not len(unseen):
            return None
        utree = cKDTree(unseen.points)
        t = self._target
        if t is not None and t.version == planner.version and t.node != start and np.isfinite(dist[t.node]):
            gain = float(self._gains(graph, np.array([t.node]), unseen, weights, mv, utree, robust=True)[0])
            if gain >= max(self.cfg.min_gain, self.cfg.reselect_fraction * t.gain0):
                util = gain / (dist[t.node] + self.cfg.cost_offset_m)
                return self._choice(graph, table, pred, start, t.node, gain, util, 1, kept=True)
        self._target = None
        nodes = self._candidates(graph, dist, start)
        if not len(nodes):
            return None
        gains = self._gains(graph, nodes, unseen, weights, mv, utree)
        util = np.where(gains >= self.cfg.min_gain, gains / (dist[nodes] + self.cfg.cost_offset_m), -np.inf)
        if self.cfg.robust_top > 0:  # the best few again, averaged over the pose the robot may really have
            top = np.argsort(-util, kind="stable")[: self.cfg.robust_top]
            top = top[np.isfinite(util[top])]
            if len(top):
                gains[top] = self._gains(graph, nodes[top], unseen, weights, mv, utree, robust=True)
                rest = np.setdiff1d(np.arange(len(nodes)), top)
                util[rest] = -np.inf
                util[top] = np.where(gains[top] >= self.cfg.min_gain,
                                     gains[top] / (dist[nodes[top]] + self.cfg.cost_offset_m), -np.inf)
        best = int(np.argmax(util))
        if not np.isfinite(util[best]):
            return None
        node = int(nodes[best])
        self._target = _Target(planner.version, node, float(gains[best]))
        return self._choice(graph, table, pred, start, node, float(gains[best]), float(util[best]), len(nodes))

    @staticmethod
    def plan_result(planner, choice: InspectChoice) -> PlanResult:
        """The path to a chosen view as the planner's ``PlanResult`` (cause EXECUTING)."""
        graph = _graph(planner)
        nodes, prims = choice.nodes, choice.primitives
        states = [graph.state(v) for v in nodes]
        return PlanResult(PlanStatus.FOUND, cause=PlannerCause.EXECUTING, nodes=list(nodes),
                          points=np.array([s[0] for s in states]), normals=np.array([s[1] for s in states]),
                          headings=np.array([s[2] for s in states]), primitives=[PRIMITIVES[a] for a in prims],
                          magnitudes=[graph.magnitude_of(u, a) for u, a in zip(nodes[:-1], prims)],
                          radii=[graph.radius_of(u, a) for u, a in zip(nodes[:-1], prims)],
                          reason=(f"inspection explores: no view gains, open surface in view {choice.gain:.0f}"
                                  if choice.exploring else
                                  f"inspection view: expected gain {choice.gain:.0f} surfels, utility {choice.utility:.0f}/m"),
                          goal_count=choice.candidates)

    def _gains(self, graph: StateGraph, nodes: np.ndarray, unseen: Surfels, weights: np.ndarray, mv: _MapView,
               tree: cKDTree, robust: bool = False) -> np.ndarray:
        """Expected gain of each node's predicted camera on the open surfels (``weights``: their
        uncertainty); ``robust``: the mean over the nominal pose and the state rolled by
        +-``view_roll_deg`` about its heading (the error of the map's normal on thin stems)."""
        p, n, b = _states(graph, nodes)
        if not robust or self.cfg.view_roll_deg <= 0:
            rolls = [(n, b)]
        else:
            a = math.radians(self.cfg.view_roll_deg)
            m = np.cross(b, n)
            rolls = [(n, b)] + [(math.cos(r) * n + math.sin(r) * m, b) for r in (a, -a)]
        poses = np.concatenate([self.camera_poses(p, nn, bb) for nn, bb in rolls])
        cam, surf, prob = seen_views(poses, unseen.points, unseen.normals, mv.occupancy, self.config.camera, self.cfg,
                                     tree)
        own = _on_own_stem(unseen, surf, p[cam % len(nodes)], b[cam % len(nodes)], self.cfg.own_stem_m,
                           self._heading_slope)
        w = np.where(own, 0.0, prob * weights[surf])
        g = np.bincount(cam, weights=w, minlength=len(poses)).astype(float)
        return g.reshape(len(rolls), len(nodes)).mean(axis=0)

    def _candidates(self, graph: StateGraph, dist: np.ndarray, start: int,
                    limit: int | None = -1) -> np.ndarray:
        """Reachable states, not the start nor one stood on, thinned to one per cell and sign pair
        (the nearest by path), at most ``limit`` (-1: ``max_candidates``; None: all) the nearest."""
        limit = self.cfg.max_candidates if limit == -1 else limit
        nodes = np.flatnonzero(np.isfinite(dist))
        nodes = nodes[nodes != start]
        if not len(nodes):
            return nodes
        p, n, b = _states(graph, nodes)
        keep = np.ones(len(nodes), bool)
        tol = 0.75 * graph.resolution
        for vp, vn, vb in self._visited:
            keep &= ~((np.linalg.norm(p - vp, axis=1) <= tol) & (n @ vn > 0.9) & (b @ vb > 0.9))
        nodes, p = nodes[keep], p[keep]
        cell = np.floor(p / self.cfg.candidate_cell_m).astype(np.int64)
        bits = (nodes & 3).astype(np.int64)
        order = np.lexsort((dist[nodes], bits, cell[:, 2], cell[:, 1], cell[:, 0]))
        c, bo = cell[order], bits[order]
        first = np.ones(len(order), bool)
        first[1:] = np.any(c[1:] != c[:-1], axis=1) | (bo[1:] != bo[:-1])
        nodes = nodes[order[first]]
        if limit is not None and len(nodes) > limit:
            nodes = nodes[np.argsort(dist[nodes], kind="stable")[:limit]]
        return nodes

    @staticmethod
    def _choice(graph: StateGraph, table: np.ndarray, pred: np.ndarray, start: int, node: int, gain: float,
                util: float, candidates: int, kept: bool = False) -> InspectChoice:
        path, prims = route_to(graph, table, pred, start, node)
        return InspectChoice(path, prims, gain, util, candidates, kept)


def _on_own_stem(surfels: Surfels, idx: np.ndarray, p: np.ndarray, b: np.ndarray, radius: float,
                 slope: float) -> np.ndarray:
    """Per (surfel idx, state p, b) pair: a stem surfel inside the cone round the state's heading
    from its contact point (``radius`` plus ``slope`` per metre along it: the map's heading error
    on a thin stem), i.e. on the stem the robot stands on. The camera looks up that stem from
    the mount, so its surface within the pest range lies below the image's lower edge; a
    predicted view that sees it owes it to the map's normal and heading errors, and the real
    camera books none of it."""
    if radius <= 0 or not len(idx):
        return np.zeros(len(idx), bool)
    d = surfels.points[idx] - p
    along = np.einsum("ij,ij->i", d, b)
    perp = np.linalg.norm(d - along[:, None] * b, axis=1)
    return (surfels.kind[idx] == STEM) & (perp <= radius + slope * np.abs(along))


def _graph(planner) -> StateGraph:
    if planner.graph is None or len(planner.graph) == 0:
        raise PlannerInputError("no traversable map yet")
    return planner.graph


def _states(graph: StateGraph, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, n, b) rows of node ids (sign bits applied)."""
    m = graph.manifold
    i = nodes >> 2
    sn = np.where(nodes & 2, -1.0, 1.0)[:, None]
    sb = np.where(nodes & 1, -1.0, 1.0)[:, None]
    return m.points[i], sn * m.normals[i], sb * m.headings[i]


__all__ = ["InspectGoal", "InspectChoice", "Inspector", "Region", "PRIMITIVES"]
