"""Planner benchmark: receding-horizon replan time on the four plant presets at 2-5 mm maps.

The anchor is the paper's 1 s stationary window per step; the target is a median replan under
50 ms. For each plant and resolution the map is the plant's ground truth voxelised (stems
traversable, leaves obstacles), the start is on the main stem near its base, and two goals are
planned: a state goal (the reachable stem point farthest along the manifold from the start) and
a visibility goal (a leaf point, seen from the stem). A replan is what the service does after
every action: an A* from the next state of the previous plan, same goal, same map version.
Goal setup (goal states, goal mask, heuristic) is done once per goal and map version and is
reported apart, as is the map build (manifold + successor tables).

    python -m bench.planner                       # table
    python -m bench.planner --json                # JSON list of flat rows
    python -m bench.planner --plants olea --resolutions 0.002 --engines compiled python
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from cli.format import table
from services.planner.astar import have_compiled
from services.planner.config import PlannerConfig
from services.planner.planner import Planner, StateGoal, VisibilityGoal
from sim.groundtruth import plant_map
from sim.plants import make_plant

PRESETS = ("dracaena", "olea", "monstera", "ficus")


def _reach_costs(planner: Planner, start: int) -> np.ndarray:
    """Cost from ``start`` to every node (inf where unreachable), by one Dijkstra."""
    g = planner.graph
    n = len(g)
    src = np.repeat(np.arange(n), 4)
    dst = g.node_succ.reshape(-1)
    ok = dst >= 0
    A = scipy.sparse.csr_matrix((g.node_cost.reshape(-1)[ok], (src[ok], dst[ok])), shape=(n, n))
    return scipy.sparse.csgraph.dijkstra(A, indices=start)


def _start(plant, planner: Planner) -> int:
    seg = plant.skeleton[0]
    p = seg.points[0] + np.array([0.0, 0.0, 0.05])
    i = int(np.argmin(np.linalg.norm(planner.manifold.points - p, axis=1)))
    return planner.locate(planner.manifold.points[i])


def _goals(plant, planner: Planner, start: int, trav: np.ndarray, obs: np.ndarray, rng) -> list:
    cost = _reach_costs(planner, start)
    per_centroid = np.min(cost.reshape(-1, 4), axis=1)
    finite = np.isfinite(per_centroid)
    goals = []
    far = int(np.argmax(np.where(finite, per_centroid, -1)))
    goals.append(("state", StateGoal(trav[far])))
    # visibility: leaf points near reachable stem, tried nearest-first until one has a plan
    if len(obs):
        reach = trav[finite]
        from scipy.spatial import cKDTree
        d, _ = cKDTree(reach).query(obs)
        cand = np.flatnonzero((d > 0.03) & (d < 0.12) & (obs[:, 2] > trav[start >> 2, 2] + 0.1))
        rng.shuffle(cand)
        for k in cand[:15]:
            goal = VisibilityGoal(obs[k])
            if planner.plan(start, goal).status == "found":
                goals.append(("visibility", goal))
                break
    return goals


def bench_one(name: str, res: float, engines: list[str], heuristics: list[str], replans: int) -> list[dict]:
    plant = make_plant(name)
    t0 = time.perf_counter()
    trav, obs = plant_map(plant, res).clouds()
    map_s = time.perf_counter() - t0
    rows = []
    base = Planner(PlannerConfig())
    base.set_map(trav, obs, res)
    start = _start(plant, base)
    goals = _goals(plant, base, start, trav, obs, np.random.default_rng(0))
    for kind, goal in goals:
        for heuristic in heuristics:
            for engine in engines:
                cfg = PlannerConfig()
                cfg.search.engine = engine
                cfg.search.heuristic = heuristic
                planner = Planner(cfg)
                planner.set_map(trav, obs, res)
                build_ms = planner.last_build_ms
                t1 = time.perf_counter()
                planner.goal_set(goal)
                setup_ms = (time.perf_counter() - t1) * 1e3
                first = planner.plan(start, goal)
                if first.status != "found":
                    rows.append(dict(plant=name, res_mm=res * 1e3, goal=kind, engine=engine, heuristic=heuristic,
                                     status=first.status))
                    continue
                idx = np.unique(np.linspace(0, len(first.nodes) - 2, min(replans, len(first.nodes) - 1)).astype(int))
                times, exps = [], []
                for k in idx:
                    r = planner.plan(first.nodes[k], goal)
                    times.append(r.planning_ms)
                    exps.append(r.expansions)
                times, exps = np.array(times), np.array(exps)
                rows.append(dict(
                    plant=name, res_mm=round(res * 1e3, 2), goal=kind, engine=engine, heuristic=heuristic,
                    status="found", centroids=len(trav), obstacles=len(obs), goal_states=first.goal_count,
                    actions=len(first.primitives), replans=len(times),
                    median_ms=round(float(np.median(times)), 3), p95_ms=round(float(np.percentile(times, 95)), 3),
                    median_expansions=int(np.median(exps)),
                    expansions_per_s=int(exps.sum() / max(times.sum() / 1e3, 1e-9)),
                    goal_setup_ms=round(setup_ms, 1), map_build_ms=round(build_ms, 1), gt_map_s=round(map_s, 2)))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", nargs="+", default=list(PRESETS))
    ap.add_argument("--resolutions", nargs="+", type=float, default=[0.002, 0.003, 0.005])
    ap.add_argument("--engines", nargs="+", default=["compiled" if have_compiled() else "python"],
                    choices=["compiled", "python"])
    ap.add_argument("--heuristics", nargs="+", default=["paper"], choices=["paper", "graph"])
    ap.add_argument("--replans", type=int, default=25, help="replans per goal, spread along the first plan")
    ap.add_argument("--json", action="store_true", help="print a JSON list of flat rows")
    args = ap.parse_args(argv)
    if "compiled" in args.engines and not have_compiled():
        print("numba is not installed: --engines python only", file=sys.stderr)
        return 2
    rows = []
    for name in args.plants:
        for res in args.resolutions:
            rows += bench_one(name, res, args.engines, args.heuristics, args.replans)
    if args.json:
        print(json.dumps(rows))
        return 0
    cols = ["plant", "res_mm", "goal", "engine", "heuristic", "centroids", "actions", "replans", "median_ms",
            "p95_ms", "median_expansions", "expansions_per_s", "goal_setup_ms", "map_build_ms"]
    print(table(rows, cols, align="right", missing="-"))
    found = [r for r in rows if r.get("status") == "found"]
    if found:
        med = float(np.median([r["median_ms"] for r in found]))
        print(f"\nmedian of the per-goal median replan times: {med:.2f} ms (target < 50 ms; paper: 1 s window)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
