"""The paper's four experiments as simulator missions: where the robot starts, what it must reach.

The paper's goal coordinates (Table "Parameter configurations") are in its own frame and units,
which the text does not define; they cannot be placed on our plants literally. What they say is
kept: Dracaena and Ficus get a *point* goal on the main stem well above the start and part way
round it (the paper's goals have a lateral offset, so the robot must yaw as well as climb), Olea
and Monstera a *visibility* goal: a point in the canopy to be observed that the robot cannot
observe from where it starts. Each goal is computed from the plant's own skeleton, so it lies on
(or, for visibility, near) the simulated plant. Per-plant parameters are the paper's: d_ToF and
the linear step (as given, in mm; our planner's steps are set in voxels, see docs/planner.md and
``planner_step_voxels``).

``PAPER`` holds every figure the paper reports per specimen, for ``stembot bench paper``: the
table's parameters, and the one-way Chamfer distances (mean, std, median per category) of Fig.
"chamfer metrics", read off the bar chart (``seeds/figures/chamfer-metrics.png``, +-0.1 mm; the
text's averages, 3.85 mm artificial, 13.36 mm live, 37.56 mm live traversable, agree with them
to 0.06 mm). The paper reports no steps, times or SLAM error per trial.

The traversal bench's presets get a mission that exercises their feature (``TRAVERSAL_FEATURES``,
``traversal_mission``): each straight stem climbed 30 cm, the 90-degree junction crossed onto the
branch (goal 10 cm along it), the 50 mm curve followed to where its bend ends. Those goals come
from the skeleton's geometry (the junction's direction, the tangent's cumulative turning), and
the start faces the way the feature needs (towards the branch; inside the bend). Any other
plant (the crops) gets a point 30 cm up the main stem (less if a branch leaves lower: the goal
stays 6 cm below it), a quarter turn round.

A visibility target is the first of a list of candidates (``_visibility_targets``) that the
caller's ``accept`` takes: the app passes the paper's rule check on the complete map
(``app.paper_rules``), which the simulator does not import.

``custom_mission`` places a lab's own goal on any plant (an imported scan): a point goal must lie
on the stem (it is moved onto the nearest stem surface point), a visibility target within the
camera's range of the plant; anything else is a ``MissionError`` saying how far off it is.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sim.errors import SimError
from sim.plant import LABEL_LEAF, LABEL_STEM, Plant


class MissionError(SimError):
    """A mission that cannot be placed on this plant (no skeleton, a goal off the plant)."""


@dataclass(frozen=True)
class PaperRow:
    """What the paper reports for one specimen (for the side-by-side table)."""

    goal_spec: str                               # "point" | "visibility" (Table: Goal Spec.)
    goal_location: tuple[float, float, float]    # Table: Goal Loc., in the paper's own frame
    d_tof_mm: float                              # Table: ToF Dist. d_ToF
    delta_l_mm: float                            # Table: Lin. Step delta_l
    specimen: str                                # "artificial" | "live"
    height_m: float                              # Fig. mapping experiments: the specimen's height
    # Fig. chamfer metrics: category -> (mean, std, median) in mm, read off the bar chart
    chamfer_mm: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    goal_reached: bool = True                    # "executed both state and visibility specifications"


PAPER = {
    "dracaena": PaperRow("point", (-0.1, 0.3, 1.5), 21.0, 0.1, "artificial", 0.889,
                         {"all": (3.43, 3.12, 2.65), "traversable": (9.13, 19.22, 2.34),
                          "obstacle": (3.57, 3.59, 2.78)}),
    "olea": PaperRow("visibility", (0.0, 1.0, 3.0), 20.0, 0.1, "artificial", 1.219,
                     {"all": (4.38, 4.62, 2.78), "traversable": (4.52, 7.26, 2.14),
                      "obstacle": (6.35, 7.27, 4.48)}),
    "monstera": PaperRow("visibility", (0.0, 0.0, 2.5), 16.0, 0.1, "live", 1.041,
                         {"all": (6.08, 6.65, 3.87), "traversable": (23.80, 27.10, 13.01),
                          "obstacle": (6.69, 7.88, 4.18)}),
    "ficus": PaperRow("point", (1.0, 1.0, 2.3), 21.0, 0.2, "live", 1.524,
                      {"all": (20.75, 18.27, 15.45), "traversable": (51.31, 18.47, 51.04),
                       "obstacle": (21.83, 18.41, 16.84)}),
}

PAPER_TEXT = {
    "chamfer_artificial_mean_mm": 3.85,          # Dracaena and Olea
    "chamfer_live_mean_mm": 13.36,               # Monstera and Ficus
    "chamfer_live_traversable_mean_mm": 37.56,
    "moving_fraction": 0.3 / 1.3,                # 300 ms of motion, then 1 s stationary
}
"""Figures the paper's text states (Section "Mapping Accuracy", "SLAM")."""

PAPER_DELTA_L_MM = 0.1
"""The paper's usual linear step; a plant's step in voxels scales with its delta_l over this."""

POINT_GOAL_MAX_OFF_M = 0.02
"""A point goal farther than this from the stem surface is not on the stem: refused."""
VISIBILITY_MAX_OFF_M = 0.5
"""A visibility target farther than this from every plant surface (the D405's useful range) can be
seen from nowhere on the plant: refused."""
HIDDEN_RANGE_M = 0.56
"""Default visibility targets are placed at least this far from the start camera: beyond the
D405's 0.5 m useful range (the planner's ``camera.far``), so the robot cannot observe the target
from where it starts and must climb to see it (the paper's "initially occluded" regions)."""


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

    @property
    def delta_l_mm(self) -> float:
        """The paper's linear step for this plant (its usual 0.1 mm elsewhere)."""
        return self.paper.delta_l_mm if self.paper is not None else PAPER_DELTA_L_MM


def planner_step_voxels(mission: Mission, base_voxels: float) -> float:
    """The planner's UP/DOWN step for this mission, in voxels.

    The paper's delta_l (0.1 mm; 0.2 mm on Ficus) is far below one voxel, where a step cannot
    leave the nearest centroid (docs/planner.md, "Step sizes"), so the mission's step is set in
    voxels (``base_voxels``) and the paper's ratio between plants is kept: Ficus steps twice as
    far as the others."""
    return base_voxels * mission.delta_l_mm / PAPER_DELTA_L_MM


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


def _upward_path(plant: Plant) -> list[tuple[int, float, float]]:
    """(segment, s from, s to) from the main stem's base upwards: at each fork the child whose tip
    is highest (Olea's taller leader, Ficus's trunk before its side shoots)."""
    skel = plant.skeleton
    path, seg, s0 = [], 0, 0.0
    while True:
        kids = [c for c in skel.children(seg)]
        if not kids:
            path.append((seg, s0, skel[seg].length))
            return path
        top = max(kids, key=lambda c: skel[c].points[-1][2])
        if skel[seg].points[-1][2] >= skel[top].points[-1][2]:
            path.append((seg, s0, skel[seg].length))  # the parent goes on higher: stay on it
            return path
        path.append((seg, s0, skel[top].parent_s))
        seg, s0 = top, 0.0


def _start_camera(plant: Plant, segment: int, s: float, angle: float) -> np.ndarray:
    from sim.robot import RobotState, SimRobot

    return SimRobot(plant, start=RobotState(segment, s, angle)).camera_pose()[:3, 3]


def _visibility_targets(plant: Plant, start_s: float, yaw_rad: float):
    """Candidate targets (point, segment, s, angle), each 3 cm out from the stem surface a quarter
    turn round from the start, in order: on the upward path where it first lies
    ``HIDDEN_RANGE_M`` from the start camera (else at the path's top), then the other quarter
    turn there, then both a step of ``TARGET_STEP_M`` higher at a time up the path."""
    cam = _start_camera(plant, 0, start_s, 0.0)
    found, last = False, None
    for seg, a, b in _upward_path(plant):
        for s in np.arange(a if seg else start_s, b, 0.005):
            e, p, _, r = plant.skeleton[seg].radial(float(s), yaw_rad)
            q = p + (r + 0.03) * e
            last = (q, seg, float(s), yaw_rad)
            if not found and np.linalg.norm(q - cam) < HIDDEN_RANGE_M:
                continue
            if not found or (float(s) - found_s) >= TARGET_STEP_M - 1e-9 or seg != found_seg:
                found, found_s, found_seg = True, float(s), seg
                for angle in (yaw_rad, -yaw_rad):
                    e, p, _, r = plant.skeleton[seg].radial(float(s), angle)
                    yield p + (r + 0.03) * e, seg, float(s), angle
    if not found and last is not None:
        yield last


TARGET_STEP_M = 0.02
"""Visibility candidates further up the path are this far apart (``_visibility_targets``)."""
MAX_TARGET_CANDIDATES = 24
"""At most this many visibility candidates are offered to ``mission_for``'s ``accept``."""


TRAVERSAL_FEATURES = {"bench_7mm": "straight", "bench_16mm": "straight", "bench_20mm": "straight",
                      "bench_33mm": "straight", "bench_junction90": "junction", "bench_curve50": "curve"}
"""The traversal bench: which feature each preset's mission exercises (``traversal_mission``)."""
TRAVERSAL_CLIMB_M = 0.30
"""Each straight stem is climbed this far (issue 21: "each straight stem climbed 30 cm")."""
BRANCH_GOAL_M = 0.10
"""A junction mission's goal lies this far along the branch: the whole 60 mm body is past the joint."""
BODY_MARGIN_M = 0.06
"""Goals stay this far below a stem tip: the robot's body must fit on the stem above its wheels."""


def _angle_of(seg, s: float, direction: np.ndarray) -> float:
    """The robot angle at arc length ``s`` whose outward normal points most along ``direction``."""
    _, t, n, b, _ = seg.frame_at(s)
    d = np.asarray(direction, float) - float(np.dot(direction, t)) * t
    return float(np.arctan2(np.dot(d, b), np.dot(d, n)))


def _straight_mission(plant: Plant, d_tof: float, start_s: float) -> Mission:
    seg = plant.skeleton[0]
    s_goal = start_s + TRAVERSAL_CLIMB_M
    if s_goal > seg.length - BODY_MARGIN_M:
        raise MissionError(f"{plant.name}: the stem is {seg.length:.2f} m long, too short for a "
                           f"{TRAVERSAL_CLIMB_M * 100:.0f} cm climb from s={start_s:.2f} m")
    goal = _surface_point(plant, 0, s_goal, 0.0)
    return Mission(plant.name, "state", goal, 0, start_s, 0.0, d_tof, TRAVERSAL_CLIMB_M, None,
                   f"straight climb of {TRAVERSAL_CLIMB_M * 100:.0f} cm on the robot's own face",
                   {"feature": "straight", "goal_segment": 0, "goal_s": s_goal})


def _junction_mission(plant: Plant, d_tof: float, start_s: float) -> Mission:
    """Start facing the branch (so the robot pivots onto it through the inner corner, sim/robot.py),
    goal on the face it lands on (the one turned back towards the parent's base), past the joint."""
    skel = plant.skeleton
    side = [j for j in skel.junctions_on(0) if not j.parent_ends and j.s > start_s + BODY_MARGIN_M]
    if not side:
        raise MissionError(f"{plant.name}: no branch leaves the main stem above the start: no junction to cross")
    j = min(side, key=lambda j_: j_.s)
    from sim.docking import radial_direction

    angle = _angle_of(skel[0], start_s, radial_direction(j.parent_tangent, j.direction))
    child = skel[j.child]
    s_goal = min(BRANCH_GOAL_M, child.length - BODY_MARGIN_M)
    if s_goal < 0.5 * BRANCH_GOAL_M:
        raise MissionError(f"{plant.name}: the branch is {child.length:.2f} m long, too short to stand on past the junction")
    goal_angle = _angle_of(child, s_goal, -np.asarray(j.parent_tangent, float))
    goal = _surface_point(plant, j.child, s_goal, goal_angle)
    return Mission(plant.name, "state", goal, 0, start_s, angle, d_tof, (j.s - start_s) + s_goal, None,
                   f"cross the {np.degrees(j.angle):.0f}-degree junction at s={j.s:.2f} m onto the branch, "
                   f"goal {s_goal * 100:.0f} cm along it on the face turned to the stem's base",
                   {"feature": "junction", "goal_segment": j.child, "goal_s": s_goal, "junction_s": j.s})


def turning(seg) -> np.ndarray:
    """Cumulative turning angle (rad) of the segment's tangent, per centre-line point."""
    c = np.clip(np.einsum("ij,ij->i", seg.T[:-1], seg.T[1:]), -1.0, 1.0)
    return np.concatenate([[0.0], np.cumsum(np.arccos(c))])


def _curve_mission(plant: Plant, d_tof: float, start_s: float) -> Mission:
    """Goal where the bend ends (the tangent has made its whole turn), on the face inside the bend:
    the camera, tilted towards the stem, keeps a stem that bends towards it in view; on the outer
    face the stem beyond the crest bends away behind the body."""
    seg = plant.skeleton[0]
    th = turning(seg)
    if th[-1] < np.radians(60):
        raise MissionError(f"{plant.name}: the main stem turns {np.degrees(th[-1]):.0f} degrees: no curve to follow")
    s_end = float(seg.s[int(np.argmax(th >= th[-1] - np.radians(1.0)))])
    if s_end > seg.length - BODY_MARGIN_M:
        raise MissionError(f"{plant.name}: the curve ends {seg.length - s_end:.2f} m from the tip: no room for the body")
    # the inside of the bend faces where the tangent turns to: the mid-bend tangent across the start's
    s_mid = float(seg.s[int(np.argmax(th >= 0.5 * th[-1]))])
    angle = _angle_of(seg, start_s, seg.frame_at(s_mid)[1])
    goal = _surface_point(plant, 0, s_end, angle)
    return Mission(plant.name, "state", goal, 0, start_s, angle, d_tof, s_end - start_s, None,
                   f"follow the {np.degrees(th[-1]):.0f}-degree curve to its end (s={s_end:.2f} m) on the face inside the bend",
                   {"feature": "curve", "goal_segment": 0, "goal_s": s_end, "turn_deg": float(np.degrees(th[-1]))})


def traversal_mission(plant: Plant, feature: str, *, d_tof_m: float = 0.020, start_s: float = 0.04) -> Mission:
    """The traversal bench's mission for ``feature`` ("straight", "junction", "curve") on ``plant``;
    a ``MissionError`` when the plant does not have that feature where the robot can use it."""
    if plant.skeleton is None:
        raise MissionError(f"plant {plant.name!r} has no skeleton: a mission needs stem axes")
    build = {"straight": _straight_mission, "junction": _junction_mission, "curve": _curve_mission}.get(feature)
    if build is None:
        raise MissionError(f"unknown traversal feature {feature!r}; known: straight, junction, curve")
    return build(plant, d_tof_m, start_s)


SUPPORT_CLEARANCE_M = 0.015
"""A goal on a supported crop keeps this much stem surface between it and the stake, string or
post (``meta["support_xy"]``): the robot's wheels need the room, and a goal in the gap is none."""


GOAL_SIDES = {"quarter_turn": "a quarter turn round", "away_from_support": "on the face away from its support"}
"""Where a point goal sits round the stem (``Mission.extra["goal_side"]``), and how notes say it."""


def _clear_of_support(plant: Plant, start_s: float, s_goal: float, yaw_rad: float) -> tuple[float, float, str]:
    """(start angle, goal angle, ``GOAL_SIDES`` key) for a point goal: a quarter turn round from the
    start, unless that side lies against the plant's support (stake, string, post:
    ``meta["support_xy"]``); then the other quarter turn, else the face turned away from the
    support. The crops put their support behind the start face (angle 0), so the robot starts
    facing away from it."""
    xy = plant.meta.get("support_xy")
    if xy is None:
        return 0.0, yaw_rad, "quarter_turn"
    seg = plant.skeleton[0]
    away = _angle_of(seg, s_goal, seg.frame_at(s_goal)[0] - np.array([xy[0], xy[1], 0.0]))
    r_support = float(plant.meta.get("support_radius", 0.0))
    for angle in (yaw_rad, -yaw_rad):
        q = _surface_point(plant, 0, s_goal, angle)
        if np.hypot(q[0] - xy[0], q[1] - xy[1]) - r_support >= SUPPORT_CLEARANCE_M:
            return 0.0, angle, "quarter_turn"
    return 0.0, away, "away_from_support"


def mission_for(plant: Plant, *, climb_m: float | None = None, yaw_rad: float = np.pi / 2,
                accept: Callable[["Mission"], bool] | None = None) -> Mission:
    """The paper's mission for a preset, the traversal bench's for a bench preset (unless
    ``climb_m`` asks for a plain climb), or a plain climb on any other plant.

    A visibility mission's target is the first candidate (``_visibility_targets``) that
    ``accept`` takes (the app passes the paper's rule check: a target no stem state sees, or
    none connected to the start, is no mission); with none taken, the first candidate, and
    ``extra["accepted"]`` False says so."""
    if plant.skeleton is None:
        raise MissionError(f"plant {plant.name!r} has no skeleton: a mission needs stem axes")
    name = plant.name
    if name in TRAVERSAL_FEATURES and climb_m is None:
        return traversal_mission(plant, TRAVERSAL_FEATURES[name])
    paper = PAPER.get(name)
    d_tof = (paper.d_tof_mm / 1000.0) if paper else 0.020
    start_s = 0.04
    top = _below_first_leaf_or_branch(plant, 0, margin=0.06)
    if paper is None or paper.goal_spec == "point":
        # the paper's point goals are high on the main stem and off to one side of the start
        climb = climb_m if climb_m is not None else min(0.30, top - start_s)
        s_goal = start_s + max(climb, 0.02)
        start_angle, goal_angle, side = _clear_of_support(plant, start_s, s_goal, yaw_rad)
        goal = _surface_point(plant, 0, s_goal, goal_angle)
        return Mission(name, "state", goal, 0, start_s, start_angle, d_tof, s_goal - start_s, paper,
                       f"point on the main stem, {GOAL_SIDES[side]} from the start",
                       {"goal_side": side})
    # visibility: a point beside the stem, out of the camera's range from the start
    cam = _start_camera(plant, 0, start_s, 0.0)
    first = None
    for k, (target, seg, s, angle) in enumerate(_visibility_targets(plant, start_s, yaw_rad)):
        if k >= MAX_TARGET_CANDIDATES:
            break
        d = float(np.linalg.norm(target - cam))
        where = ("out of the camera's range from the start" if d >= HIDDEN_RANGE_M else
                 "at the top of the stem (the plant is too short to put it out of range)")
        turn = "a quarter turn round" if angle == yaw_rad else "a quarter turn the other way round"
        mission = Mission(name, "visibility", target, 0, start_s, 0.0, d_tof, 0.0, paper,
                          f"a point 3 cm beside the stem (segment {seg}, s={s:.2f} m), {turn}, {d:.2f} m "
                          f"from the start camera: {where}",
                          {"target_segment": seg, "target_s": s, "start_range_m": d, "candidate": k,
                           "accepted": accept is None})
        if first is None:
            first = mission
        if accept is None:
            return mission
        if accept(mission):
            return dataclasses.replace(mission, extra={**mission.extra, "accepted": True})
    assert first is not None
    return dataclasses.replace(first, extra={**first.extra, "accepted": False})


def custom_mission(plant: Plant, kind: str, point, *, d_tof_m: float = 0.020, start_s: float = 0.04) -> Mission:
    """A lab's own goal on ``plant``: ``kind`` "state" (a point on the stem) or "visibility"
    (a target to observe). Raises ``MissionError`` when the goal is not usable on this plant."""
    if plant.skeleton is None:
        raise MissionError(f"plant {plant.name!r} has no skeleton: a mission needs stem axes "
                           "(an imported stem mesh must be one roughly vertical trunk, or pass a skeleton)")
    if kind not in ("state", "visibility"):
        raise MissionError(f"goal kind must be 'state' or 'visibility', got {kind!r}")
    q = np.asarray(point, float).reshape(-1)
    if q.shape != (3,) or not np.isfinite(q).all():
        raise MissionError(f"the goal must be 3 finite numbers (x y z in metres), got {point!r}")
    seg0 = plant.skeleton[0]
    if seg0.length < start_s + 0.05:
        raise MissionError(f"the stem is {seg0.length:.3f} m long: too short to put the robot on it")
    pts, labels = plant.sample_surface(100_000, seed=3)
    from scipy.spatial import cKDTree

    if kind == "state":
        stem = pts[labels == LABEL_STEM]
        if not len(stem):
            raise MissionError("the plant has no stem surface: a point goal must be on the stem")
        d, i = cKDTree(stem).query(q)
        if d > POINT_GOAL_MAX_OFF_M:
            raise MissionError(f"goal ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}) m is {d * 1000:.0f} mm from the stem "
                               f"surface (at most {POINT_GOAL_MAX_OFF_M * 1000:.0f} mm): a point goal must lie on the "
                               f"stem; the plant spans {_extent(pts)}")
        goal = stem[i]
        s_goal = seg0.closest(goal)[0]
        return Mission(plant.name, "state", goal, 0, start_s, 0.0, d_tof_m, max(s_goal - start_s, 0.0), None,
                       f"the given point, moved {d * 1000:.1f} mm onto the stem surface", {"given": q.tolist()})
    d, _ = cKDTree(pts[np.isin(labels, (LABEL_STEM, LABEL_LEAF))]).query(q)
    if d > VISIBILITY_MAX_OFF_M:
        raise MissionError(f"visibility target ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}) m is {d:.2f} m from the plant "
                           f"(at most {VISIBILITY_MAX_OFF_M:.1f} m, the camera's range); the plant spans {_extent(pts)}")
    return Mission(plant.name, "visibility", q, 0, start_s, 0.0, d_tof_m, 0.0, None,
                   f"the given target, {d * 1000:.0f} mm from the nearest plant surface")


def _extent(pts: np.ndarray) -> str:
    lo, hi = pts.min(0), pts.max(0)
    return "x {:.2f}..{:.2f}, y {:.2f}..{:.2f}, z {:.2f}..{:.2f} m".format(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
