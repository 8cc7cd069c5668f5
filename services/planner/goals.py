"""Goal specifications, the goal test and the heuristics, over a ``StateGraph``.

A goal set S_goals is a list of states (p_g, optional n_g, optional b_g): one for a state goal,
many for a visibility goal. Paper, "Goal Condition": a node (p, n, b) is a goal when for some
g, ||p - p_g|| <= d_goal, n.n_g > 0 and b.b_g > 0 (a missing n_g or b_g drops its test).
Paper, "Cost Function and Heuristic": h = min_g ||p - p_g|| + w_theta arccos(b.b_g). Both are
evaluated for every node at once (vectorised) and handed to the search as lists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from services.planner.errors import PlannerInputError
from services.planner.graph import StateGraph

HEURISTIC_NEAREST_GOALS = 32
"""The paper's min over goals is taken over each centroid's 32 nearest goals (by position): the
heading term is at most w_theta pi, so a far goal almost never wins, and N x 32 stays cheap
where N x G (thousands of visibility goals) would not."""


def _vec3(value, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise PlannerInputError(f"{what} must be 3 finite numbers, got {value!r}")
    return arr


def _unit(value, what: str) -> np.ndarray | None:
    if value is None:
        return None
    v = _vec3(value, what)
    norm = np.linalg.norm(v)
    if norm < 1e-9:
        raise PlannerInputError(f"{what} must not be the zero vector")
    return v / norm


@dataclass(frozen=True)
class StateGoal:
    """Reach ``point`` (within d_goal), optionally with n.normal > 0 and b.heading > 0."""

    point: tuple
    normal: tuple | None = None
    heading: tuple | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", tuple(_vec3(self.point, "goal point")))
        for name in ("normal", "heading"):
            v = _unit(getattr(self, name), f"goal {name}")
            object.__setattr__(self, name, None if v is None else tuple(v))


@dataclass(frozen=True)
class VisibilityGoal:
    """Reach any state from which ``target`` is in the camera frustum and not occluded."""

    target: tuple

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", tuple(_vec3(self.target, "visibility target")))


@dataclass
class GoalStates:
    """S_goals: positions (G, 3) and unit normals / headings (G, 3), NaN rows where unconstrained."""

    points: np.ndarray
    normals: np.ndarray
    headings: np.ndarray
    exact: np.ndarray | None = None
    """Per goal (optional): True where the goal is its own node only (``nodes``), not the paper's
    d_goal ball round it: a view checked from that camera alone, where a state 10 mm away and
    turned by up to 90 degrees need not see the target."""
    nodes: np.ndarray | None = None

    @classmethod
    def single(cls, goal: StateGoal) -> "GoalStates":
        nan = np.full(3, np.nan)
        return cls(np.array([goal.point]), np.array([goal.normal if goal.normal else nan]),
                   np.array([goal.heading if goal.heading else nan]))

    def __len__(self) -> int:
        return len(self.points)


def state_meets_goal(goal: StateGoal, p: np.ndarray, n: np.ndarray, b: np.ndarray, d_goal: float) -> bool:
    """The paper's goal condition for one state of the robot's own (from its pose): it needs no
    map voxel where the robot stands, so a robot standing at the goal knows it is there even
    when the camera, looking up the stem, never mapped that side of it."""
    if np.linalg.norm(np.asarray(p, float) - np.asarray(goal.point)) > d_goal:
        return False
    if goal.normal is not None and float(np.dot(n, goal.normal)) <= 0:
        return False
    return goal.heading is None or float(np.dot(b, goal.heading)) > 0


def goal_mask(graph: StateGraph, goals: GoalStates, d_goal: float) -> np.ndarray:
    """Boolean per node: the paper's goal condition against any goal of the set."""
    m = graph.manifold
    mask = np.zeros(len(graph), dtype=bool)
    if len(goals) == 0 or len(m) == 0:
        return mask
    near = m.tree.query_ball_point(goals.points, d_goal)
    for g, idx in enumerate(near):
        if goals.exact is not None and goals.exact[g]:
            assert goals.nodes is not None
            mask[int(goals.nodes[g])] = True
            continue
        if not idx:
            continue
        idx = np.asarray(idx)
        for sn in (1, -1):
            ok_n = True if np.isnan(goals.normals[g, 0]) else (sn * m.normals[idx] @ goals.normals[g] > 0)
            for sb in (1, -1):
                ok_b = True if np.isnan(goals.headings[g, 0]) else (sb * m.headings[idx] @ goals.headings[g] > 0)
                ok = np.broadcast_to(ok_n & ok_b, idx.shape)
                mask[4 * idx[ok] + (2 if sn < 0 else 0) + (1 if sb < 0 else 0)] = True
    return mask


def paper_heuristic(graph: StateGraph, goals: GoalStates, w_theta: float) -> np.ndarray:
    """h per node: min over (nearest) goals of ||p - p_g|| + w_theta arccos(b.b_g)."""
    m = graph.manifold
    h = np.zeros(len(graph))
    if len(goals) == 0 or len(m) == 0:
        return h
    k = min(HEURISTIC_NEAREST_GOALS, len(goals))
    dist, gi = cKDTree(goals.points).query(m.points, k=k)
    dist, gi = dist.reshape(len(m), k), gi.reshape(len(m), k)
    bg = np.nan_to_num(goals.headings[gi], nan=0.0)  # (N, k, 3); unconstrained -> no angle term
    has = ~np.isnan(goals.headings[gi][:, :, 0])
    cosang = np.einsum("nj,nkj->nk", m.headings, bg)
    for sb, offset in ((1, 0), (-1, 1)):
        ang = np.where(has, np.arccos(np.clip(sb * cosang, -1.0, 1.0)), 0.0)
        hv = np.min(dist + w_theta * ang, axis=1)
        h[0 + offset::4] = hv
        h[2 + offset::4] = hv
    return h


def graph_heuristic(graph: StateGraph, mask: np.ndarray) -> np.ndarray:
    """Exact cost-to-go (inf where no goal is reachable): Dijkstra from the goals, edges reversed."""
    n = len(graph)
    h = np.full(n, np.inf)
    goals = np.flatnonzero(mask)
    if len(goals) == 0 or n == 0:
        return h
    src = np.repeat(np.arange(n), 4)
    dst = graph.node_succ.reshape(-1)
    w = graph.node_cost.reshape(-1)
    ok = dst >= 0
    # reversed graph: an edge u->v of cost c becomes v->u, so distances from goals = cost-to-go
    rev = scipy.sparse.csr_matrix((w[ok], (dst[ok], src[ok])), shape=(n, n))
    return scipy.sparse.csgraph.dijkstra(rev, directed=True, indices=goals, min_only=True)
