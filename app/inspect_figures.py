"""An inspection's figures against the simulator's truth: coverage, pests found, recall in time.

* **Coverage**: the share of the plant's true leaf-underside and stem surface (inside the
  region) that the true camera poses saw close enough, by the planner's own sensor model
  (``services.planner.inspect_view``: field of view, the range where a 1 mm pest spans 3 px,
  facing, occlusion) on the ground-truth map: one yardstick for every strategy.
* **Pests**: the detector's fused pests (``semantics/pests``) against the true ones by kind
  (``gallery.score_lines``): recall over the pests the detector's frames showed (>= 4 px in some
  processed frame, from the true poses) and over every pest in the region; precision.
* **Recall in time**: the same score on each ``semantics/pests`` message as it arrived.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.inspect_mission import InspectionResult
from services.semantics.detector.evaluate import score_map

TRUTH_RESOLUTION_M = 0.004   # the ground-truth map the coverage is measured on
MAX_VIEW_FRAMES = 300        # processed frames checked for visible pests (evenly thinned)
MAX_CURVE_POINTS = 80
MIN_PIXELS = 4               # a pest "shown" to the detector (evaluate.score_frame's threshold)


@dataclass
class CurvePoint:
    t_s: float                # since the goal (or the routine) started
    recall_under: float       # underside pests in the region found / all of them
    recall_all: float
    precision: float          # nan without estimates
    estimates: int


@dataclass
class InspectionFigures:
    truth_ids: list[int]                  # pests in the region
    under_ids: list[int]                  # ... on leaf undersides
    seen_ids: set[int]                    # ... shown to the detector
    score_lines_seen: list[str]           # by kind, recall over the pests shown
    score_lines_under: list[str]          # undersides only
    recall_under: float                   # over every underside pest in the region
    recall_all: float
    precision: float
    curve: list[CurvePoint] = field(default_factory=list)
    coverage: dict[str, tuple[int, int]] = field(default_factory=dict)   # kind -> (seen, total) surfels
    planner_coverage: float | None = None

    def coverage_fraction(self, kind: str | None = None) -> float:
        seen, total = (sum(v[0] for v in self.coverage.values()), sum(v[1] for v in self.coverage.values())) \
            if kind is None else self.coverage.get(kind, (0, 0))
        return seen / total if total else 0.0

    def time_to(self, recall: float, under: bool = True) -> float | None:
        """First time the recall reached ``recall`` (None: never)."""
        for p in self.curve:
            if (p.recall_under if under else p.recall_all) >= recall - 1e-9:
                return p.t_s
        return None

    def recall_at(self, t_s: float, under: bool = True) -> float:
        """The recall at ``t_s`` (the last message before it; 0 before the first)."""
        out = 0.0
        for p in self.curve:
            if p.t_s <= t_s + 1e-9:
                out = p.recall_under if under else p.recall_all
        return out


def region_pests(plant, region) -> list:
    """The plant's true pests inside ``region`` (six numbers, None: all)."""
    pests = list(plant.pests.pests) if plant.pests is not None else []
    if region is None:
        return pests
    lo, hi = np.asarray(region[:3], float), np.asarray(region[3:], float)
    return [p for p in pests if np.all(p.position >= lo) and np.all(p.position <= hi)]


def shown_pests(result: InspectionResult, scene=None) -> set[int]:
    """Ids of the pests that covered >= ``MIN_PIXELS`` in some frame the detector processed (true
    poses of those frames, the bridge's own scene)."""
    from sim.pests import pest_views
    from sim.scene import make_scene

    plant = result.plant
    log, ilog = result.mission.log, result.log
    if plant.pests is None or not len(plant.pests) or ilog.intrinsics is None:
        return set()
    with log.lock:
        truth = dict(log.truth)
    with ilog.lock:
        seqs = sorted(s for s in set(ilog.detected_seqs) if s in truth)
    if len(seqs) > MAX_VIEW_FRAMES:
        seqs = [seqs[i] for i in np.linspace(0, len(seqs) - 1, MAX_VIEW_FRAMES).round().astype(int)]
    scene = scene if scene is not None else make_scene(plant, seed=result.config.mission.seed)
    out: set[int] = set()
    for s in seqs:
        out.update(v.pest_id for v in pest_views(scene, plant.pests, ilog.intrinsics, truth[s][1], min_pixels=MIN_PIXELS))
    return out


def truth_coverage(result: InspectionResult) -> dict[str, tuple[int, int]]:
    """(seen, total) target surfels per kind on the plant's ground-truth map, seen from the true
    camera poses of the run (every pose the bridge published, thinned to one per 5 mm / 5 deg)."""
    from services.planner.config import PlannerConfig
    from services.planner.inspect import InspectGoal, Inspector
    from services.planner.inspect_coverage import coverage_along
    from services.planner.planner import Planner
    from sim.groundtruth import plant_map

    log = result.mission.log
    with log.lock:
        poses = [T for _, (_, T) in sorted(log.truth.items())]
    poses = _thin(poses)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    trav, obs = plant_map(result.mission.plant, TRUTH_RESOLUTION_M).clouds()
    planner.set_map(trav, obs, TRUTH_RESOLUTION_M)
    region = result.config.region
    ins = Inspector(InspectGoal(region, 1.0, 1e4), cfg)
    mv = ins.map_view(planner)
    if not poses or not len(mv.surfels):
        return {k: (0, int(v[1])) for k, v in ins.book.coverage(mv.surfels).by_kind.items()}
    return dict(coverage_along(poses, mv.surfels, mv.occupancy, cfg.camera, cfg.inspect)[-1].by_kind)


def _thin(poses: list[np.ndarray], move_m: float = 0.005, turn_deg: float = 5.0) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for T in poses:
        if out:
            last = out[-1]
            cos = (np.trace(last[:3, :3].T @ T[:3, :3]) - 1) / 2
            if (np.linalg.norm(T[:3, 3] - last[:3, 3]) < move_m
                    and np.degrees(np.arccos(np.clip(cos, -1, 1))) < turn_deg):
                continue
        out.append(T)
    return out


def _recalls(estimates, truth: list, under: list) -> tuple[float, float, float]:
    ids = {p.id for p in truth}
    sc = score_map(estimates, truth, ids)
    su = score_map(estimates, under, {p.id for p in under}).pooled()
    pooled = sc.pooled()
    rec_all = pooled.found / len(truth) if truth else float("nan")
    rec_under = su.found / len(under) if under else float("nan")
    return rec_under, rec_all, pooled.precision


def recall_curve(result: InspectionResult, truth: list, under: list) -> list[CurvePoint]:
    with result.log.lock:
        msgs = list(result.log.pests)
    t0 = result.mission.t_goal_sent
    msgs = [(t, m) for t, m in msgs if t >= t0]
    if len(msgs) > MAX_CURVE_POINTS:
        msgs = [msgs[i] for i in np.linspace(0, len(msgs) - 1, MAX_CURVE_POINTS).round().astype(int)]
    out = []
    for t, m in msgs:
        ru, ra, pr = _recalls(m.pests, truth, under)
        out.append(CurvePoint(t - t0, ru, ra, pr, len(m.pests)))
    return out


def inspection_figures(result: InspectionResult, with_coverage: bool = True) -> InspectionFigures:
    """Every figure of the inspection against the truth (coverage takes a ground-truth map)."""
    from services.semantics.detector.gallery import score_lines

    truth = region_pests(result.plant, result.config.region)
    under = [p for p in truth if p.side == "under"]
    seen = shown_pests(result) & {p.id for p in truth}
    final = result.final_pests
    ests = list(final.pests) if final is not None else []
    _, lines_seen = score_lines(ests, truth, seen)
    _, lines_under = score_lines(ests, truth, seen, only_sides=("under",))
    ru, ra, pr = _recalls(ests, truth, under)
    info = result.mission.log.infos.get("planner")
    cov = info.stats.get("coverage") if info is not None else None
    return InspectionFigures([p.id for p in truth], [p.id for p in under], seen, lines_seen, lines_under, ru, ra, pr,
                             recall_curve(result, truth, under),
                             truth_coverage(result) if with_coverage else {},
                             float(cov) if isinstance(cov, (int, float)) else None)
