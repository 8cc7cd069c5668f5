"""A* over a ``StateGraph``: the paper's graph search, with f = g + weight * h.

The graph's successor and cost tables are precomputed per map version, the goal mask and the
heuristic per goal and map version, so a search only indexes arrays. Among equal f the deeper
node (larger g) pops first: on a stem many paths tie (UP then LEFT = LEFT then UP) and this
walks one of them instead of widening the whole plateau. Nodes whose h is infinite (the graph
heuristic proved no goal reachable from them) are never pushed. A popped node is closed for
good (no re-opening), as in the paper's search. The search ends when it pops a goal (found),
runs out of open nodes (unreachable: every state reachable from the start was tried) or passes
``max_expansions`` (unreachable within the budget).

Two implementations of the same loop, with the same heap order and therefore the same result:
a numba-compiled one (used when numba is installed; ~50x faster, which is what brings a 2 mm
replan under the paper's 1 s window by two orders of magnitude) and a pure-Python one.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from common.messages import PlannerCause
from services.planner.graph import StateGraph

try:  # optional accelerator: identical algorithm, compiled
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None


@dataclass
class SearchResult:
    """Nodes from start to goal and the primitive index (0..3 = UP, DOWN, LEFT, RIGHT) between them.
    ``cause``: EXECUTING when found, NO_PATH when not (``reason`` says which way it ended)."""

    found: bool
    nodes: list[int] = field(default_factory=list)
    primitives: list[int] = field(default_factory=list)
    expansions: int = 0
    reason: str = ""
    engine: str = "python"
    cause: PlannerCause = PlannerCause.EXECUTING


def have_compiled() -> bool:
    """True when the numba kernel is available."""
    return numba is not None


def astar(graph: StateGraph, start: int, is_goal: np.ndarray, h: np.ndarray, weight: float = 1.0,
          max_expansions: int = 2_000_000, engine: str = "auto", succ: np.ndarray | None = None) -> SearchResult:
    """Search from node ``start`` for any node with ``is_goal[node]`` (``h``: heuristic per node).

    ``engine``: "auto" (compiled when available), "compiled" or "python". ``succ``: a successor
    table to use instead of the graph's (the graph's with some edges removed, -1: the robot was
    seen not to move with that primitive there); None: the graph's own.
    """
    if math.isinf(h[start]):
        return SearchResult(False, reason="no goal state is reachable from the start", cause=PlannerCause.NO_PATH)
    use_compiled = engine == "compiled" or (engine == "auto" and numba is not None)
    table = graph.node_succ if succ is None else succ
    if use_compiled:
        if numba is None:
            raise RuntimeError("engine='compiled' needs numba, which is not installed")
        status, path, prims, expansions = _kernel()(table, graph.node_cost, is_goal, h,
                                                    int(start), float(weight), int(max_expansions))
        nodes, primitives, name = path.tolist(), prims.tolist(), "compiled"
    else:
        lists = graph.lists() if succ is None else (succ.tolist(), graph.lists()[1])
        status, nodes, primitives, expansions = _astar_python(lists, start, is_goal, h, weight, max_expansions)
        name = "python"
    if status == 0:
        return SearchResult(True, nodes, primitives, expansions, engine=name)
    if status == 1:
        reason = f"no goal within {max_expansions} expansions"
    else:
        reason = f"every state reachable from the start was searched ({expansions}); none is a goal"
    return SearchResult(False, expansions=expansions, reason=reason, engine=name, cause=PlannerCause.NO_PATH)


def _astar_python(lists: tuple[list, list], start: int, is_goal: np.ndarray, h: np.ndarray, weight: float,
                  max_expansions: int):
    succ, cost = lists
    goal = bytes(np.asarray(is_goal, dtype=np.uint8))
    hl = h.tolist() if isinstance(h, np.ndarray) else h
    closed = bytearray(len(succ))
    best = {start: 0.0}
    parent: dict[int, tuple[int, int]] = {}
    heap = [(weight * hl[start], -0.0, start)]
    pop, push = heapq.heappop, heapq.heappush
    expansions = 0
    inf = math.inf
    while heap:
        _, g, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        g = -g
        if goal[u]:
            nodes, prims = [u], []
            while u in parent:
                u, a = parent[u]
                nodes.append(u)
                prims.append(a)
            nodes.reverse()
            prims.reverse()
            return 0, nodes, prims, expansions
        expansions += 1
        if expansions >= max_expansions:
            return 1, [], [], expansions
        su, cu = succ[u], cost[u]
        for a in range(4):
            v = su[a]
            if v < 0 or closed[v]:
                continue
            ng = g + cu[a]
            if ng < best.get(v, inf):
                hv = hl[v]
                if hv == inf:
                    continue
                best[v] = ng
                parent[v] = (u, a)
                push(heap, (ng + weight * hv, -ng, v))
    return 2, [], [], expansions


_COMPILED = None


def warm_up() -> None:
    """Load (or compile) the numba kernel now, so the first real plan is not 0.5-2 s late."""
    if numba is None:
        return
    succ = np.full((1, 4), -1, np.int64)
    _kernel()(succ, np.zeros((1, 4)), np.ones(1, np.bool_), np.zeros(1), 0, 1.0, 10)


def _kernel():
    """The numba-compiled search loop (compiled on first use, cached on disk)."""
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = numba.njit(cache=True, nogil=True)(_astar_arrays)
    return _COMPILED


def _astar_arrays(succ, cost, is_goal, h, start, weight, max_expansions):
    """The same loop as ``_astar_python`` over arrays; returns (status, nodes, prims, expansions)
    with status 0 found, 1 budget exhausted, 2 open set exhausted."""
    n = succ.shape[0]
    best = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    parent_prim = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    best[start] = 0.0
    heap = [(weight * h[start], -0.0, np.int64(start))]
    expansions = 0
    while len(heap) > 0:
        item = heapq.heappop(heap)
        u = item[2]
        if closed[u]:
            continue
        closed[u] = True
        g = -item[1]
        if is_goal[u]:
            length = 1
            v = u
            while parent[v] >= 0:
                v = parent[v]
                length += 1
            nodes = np.empty(length, np.int64)
            prims = np.empty(length - 1, np.int64)
            v = u
            for k in range(length - 1, -1, -1):
                nodes[k] = v
                if k > 0:
                    prims[k - 1] = parent_prim[v]
                    v = parent[v]
            return 0, nodes, prims, expansions
        expansions += 1
        if expansions >= max_expansions:
            return 1, np.empty(0, np.int64), np.empty(0, np.int64), expansions
        for a in range(4):
            v = succ[u, a]
            if v < 0 or closed[v]:
                continue
            ng = g + cost[u, a]
            if ng < best[v]:
                hv = h[v]
                if hv == np.inf:
                    continue
                best[v] = ng
                parent[v] = u
                parent_prim[v] = a
                heapq.heappush(heap, (ng + weight * hv, -ng, np.int64(v)))
    return 2, np.empty(0, np.int64), np.empty(0, np.int64), expansions
