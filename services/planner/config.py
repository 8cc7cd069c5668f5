"""Planner configuration: the paper's parameters as defaults, with the reasons where we differ.

Every length is in metres, every angle in radians unless the name says otherwise. Every section
derives from ``common.config.ConfigSection`` (its own ``check()``; ``validate()`` runs it and each
nested section's) and is resolved by ``common.config`` (defaults, file, environment, ``--set``),
e.g. ``--set search.weight=1.5`` or ``STEMBOT_PLANNER_MANIFOLD__R_BRANCH=0.1``. The camera view's
defaults come from the robot's mount (``common.robot_geometry``) and the D405 (``common.d405``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common import d405
from common.config import ConfigSection, require_one_of
from common.errors import ConfigError
from common.robot_geometry import MOUNT_OUT_M, MOUNT_TILT_RAD, MOUNT_UP_M, WHEEL_BASE_M
from services.planner.inspect_config import InspectConfig


@dataclass
class ManifoldConfig(ConfigSection):
    """Local geometry estimation (paper: "Local Geometry Estimation", Table I)."""

    r_normal: float = 0.005
    """PCA radius for the surface normal n (paper: 5 mm; the patch is about planar at that size)."""
    normal_min_neighbors: int = 6
    """Fewer neighbours than this within r_normal (thin stems, coarse maps: a 5 mm map has at
    most the 6 face neighbours inside 5 mm) and the normal falls back to the k nearest."""
    normal_knn: int = 12
    """k of the k-nearest fallback: enough points of a surface patch for a stable plane fit."""
    r_branch: float = 0.14
    """Radius for the branch heading b (paper: 0.14 m, long enough to see the stem's axis)."""
    branch_method: str = "normals"
    """How b comes out of the r_branch neighbourhood. ``"position"``: the paper's largest principal
    component of the neighbour positions. ``"normals"`` (default): the tangent direction with the
    least spread of the neighbour normals, i.e. the cylinder axis. Both are PCA over r_branch, and
    both are projected onto the tangent plane at p. They differ at junctions: positions blend
    parent and child into one axis that turns smoothly over ~r_branch, so no single step ever
    exceeds gamma and the docking test never fires; normals pick the branch that dominates the
    neighbourhood, so b switches within one cell and the docking test decides the crossing
    (see docs/planner.md, "Junctions")."""
    branch_cell: float = 0.0175
    """Moment-cell size for the r_branch neighbourhoods (r_branch / 8). A point's neighbourhood is
    the union of cells whose mean lies within r_branch of its cell's mean: exact moments, and
    the ball's edge is blurred by one cell, for O(cells) instead of O(points x neighbours) work."""
    branch_sigma: float = 0.02
    """Gaussian weight (sigma) of a cell by its distance inside r_branch; 0 = the paper's flat ball.
    At a junction the parent stem has more points inside any 140 mm ball than the first few cm of
    the child, so a flat ball gives the child's root the parent's axis; 20 mm hands a point to its
    own branch about 20-30 mm (1-2 stem diameters) past the junction."""
    r_orient: float = 0.03
    """Radius of the local centre that orients n outwards (n.(p - centre) >= 0). Stem scale,
    not r_branch: the r_branch mean at a junction lies outside the parent stem."""

    def check(self) -> None:
        self.require_positive("r_normal", "r_branch", "branch_cell", "r_orient", prefix="manifold.")
        require_one_of("manifold.branch_method", self.branch_method, ("normals", "position"))
        if self.normal_min_neighbors < 3 or self.normal_knn < 3:
            raise ConfigError("manifold.normal_min_neighbors and normal_knn must be >= 3 (a plane needs 3 points)")


@dataclass
class SearchConfig(ConfigSection):
    """Manifold-constrained A* (paper: "Motion Planning", Table I)."""

    delta_l_voxels: float = 1.5
    """UP/DOWN step along b, in voxels. The paper's 0.1 mm never leaves the nearest voxel centroid
    (the projection returns the same state), so the step must be >= 1 voxel; 1.5 leaves the
    current voxel in every direction (the diagonal of a voxel face is 1.41 voxels)."""
    delta_a_voxels: float = 1.5
    """LEFT/RIGHT step along b x n, in voxels (the paper's 0.1 deg moves 0.03 mm on a 33 mm stem).
    As a yaw around the stem this is 1.5 voxels / radius: on 2 mm maps 49 deg on a 7 mm stem and
    10 deg on a 33 mm stem; the action's magnitude is the normal's real rotation."""
    r_robot: float = 0.006
    """A state is pruned when an obstacle centroid is closer than this (paper: r_robot, no value
    given). The check is at the contact point p, so it is the clearance the wheels need around
    a petiole, not the 67 g robot's body size."""
    gamma: float = 0.995
    """Branch detection threshold: b_t.b_t+1 < gamma marks a branch switch (paper: 0.995)."""
    epsilon: float = 0.40
    """Branch switching threshold: a switch needs |(b_t x n_t).b_t+1| < epsilon (paper: 0.40)."""
    normal_sign: str = "outward"
    """Sign of n along a path. "outward": the manifold's outward normal (the robot is always
    outside the stem). "continuity": the paper's n_t.n_t+1 > 0, which in a concave crease
    (a junction's inner corner) follows the PCA normal inwards and keeps it there."""
    w_theta: float = 1.0
    """Weight of the heading term arccos(b.b_g) in the heuristic (paper: 1.0)."""
    d_goal: float = 0.01
    """Goal distance (paper: 0.01 m)."""
    heuristic: str = "paper"
    """``"paper"``: min over goals of ||p - p_g|| + w_theta arccos(b.b_g). ``"graph"``: exact
    cost-to-go from a Dijkstra over the reversed state graph (beyond the paper; one C-speed
    sweep per goal and map version, then A* walks straight down the path)."""
    weight: float = 1.0
    """Weighted A*: f = g + weight h. 1.0 is the paper's A*."""
    yaw_radius_fallback: float = 0.0165
    """A LEFT/RIGHT step whose normals turned by < 0.01 rad (noise, a flat patch) is sent as the
    arc over this radius (the 33 mm stem, the widest the robot climbs): never a 0 rad action."""
    engine: str = "auto"
    """Search loop: "compiled" (numba), "python", or "auto" (compiled when numba is installed).
    Same algorithm and heap order, so the same plan; only the speed differs."""
    max_start_offset: float = 0.02
    """A start farther than this from every traversable centroid is off the map (an error, not a
    plan): the robot's contact point is on the stem, so a larger gap means a wrong pose or map."""
    max_start_angle_deg: float = 45.0
    """With the robot's normal known, only centroids whose normal is within this angle of it
    count for the start (its offset and its node): the stem under the robot, not another side
    of it. At the lower edge of the map (the camera sees the stem from ~12 cm ahead on) only the
    stem's flanks may be mapped near the robot; the nearest of those, 50 degrees round the stem,
    made the plan start from a state the robot was not in, and the robot cycled DOWN / UP
    there. 180: position alone (the paper)."""
    max_start_heading_deg: float = 45.0
    """With the robot's heading known, the start prefers centroids whose heading (the stem's axis
    there, either sign) is also within this angle of it, when one lies within ``max_start_offset``:
    the body rides on the stem along its axis (leaning back ~17 degrees), so a centroid whose axis
    points elsewhere is a ragged edge of the map, not a state the robot is in. Preferred, not
    required: on the 50 mm curve the body's chord lies up to 45 degrees off the axis under it.
    At the lower edge of the junction bench's map an edge centroid with its axis 48 degrees off
    made every plan start with a DOWN (along that axis), which took the robot off the map, and
    the approach brought it back: DOWN / UP for the whole mission. 180: no heading check."""
    max_expansions: int = 2_000_000
    """Hard stop for one search; a search that runs out reports unreachable, never loops."""

    def check(self) -> None:
        self.require_positive("delta_l_voxels", "delta_a_voxels", "d_goal", "weight", "yaw_radius_fallback",
                              prefix="search.")
        if not (0 < self.max_start_angle_deg <= 180):
            raise ConfigError(f"search.max_start_angle_deg must be within (0, 180], got {self.max_start_angle_deg}")
        if not (0 < self.max_start_heading_deg <= 180):
            raise ConfigError(f"search.max_start_heading_deg must be within (0, 180], got {self.max_start_heading_deg}")
        if self.r_robot < 0 or self.w_theta < 0:
            raise ConfigError("search.r_robot and search.w_theta must be >= 0")
        if not (-1.0 <= self.gamma <= 1.0):
            raise ConfigError(f"search.gamma must be within [-1, 1], got {self.gamma}")
        if self.epsilon < 0:
            raise ConfigError("search.epsilon must be >= 0")
        require_one_of("search.normal_sign", self.normal_sign, ("outward", "continuity"))
        require_one_of("search.heuristic", self.heuristic, ("paper", "graph"))
        require_one_of("search.engine", self.engine, ("auto", "compiled", "python"))
        if self.max_expansions < 1:
            raise ConfigError("search.max_expansions must be >= 1")


@dataclass
class CameraViewConfig(ConfigSection):
    """The fixed robot-to-camera transform and the D405's view, for visibility goals.

    State frame: origin at the contact point p, x = b (heading), y = n x b, z = n (outward).
    The robot's body frame (``common.robot_geometry``) is the same point with x = n, y = b x n,
    z = b. The D405 sits ``offset_n`` out from the stem and ``offset_b`` along it, looking along b
    and tilted by ``pitch_deg`` (negative: towards the stem), image-down towards the stem.
    """

    offset_n: float = MOUNT_OUT_M
    """Camera centre distance from the contact point along n (``robot_geometry.MOUNT_OUT_M``)."""
    offset_b: float = MOUNT_UP_M
    """Camera centre offset along b (``robot_geometry.MOUNT_UP_M``)."""
    pitch_deg: float = -math.degrees(MOUNT_TILT_RAD)
    """Camera tilt towards n, degrees (``robot_geometry.MOUNT_TILT_RAD``, negative: towards the
    stem, so the stem ahead is in view)."""
    hfov_deg: float = d405.HFOV_DEG
    """Horizontal field of view of the depth image (``d405.HFOV_DEG``)."""
    vfov_deg: float = d405.VFOV_DEG
    """Vertical field of view of the depth image (``d405.VFOV_DEG``)."""
    near: float = d405.NEAR_M
    """Nearest range the camera sees well (``d405.NEAR_M``)."""
    far: float = d405.FAR_M
    """Farthest useful range (``d405.FAR_M``)."""

    def check(self) -> None:
        self.require_positive("hfov_deg", "vfov_deg", "near", "far", prefix="camera.")
        if self.far <= self.near:
            raise ConfigError("camera.far must exceed camera.near")


@dataclass
class VisibilityConfig(ConfigSection):
    """Visibility goals by ray casting from the target (paper: "Goal Condition")."""

    n_rays: int = 2000
    """Rays on the Fibonacci sphere around the target (angular spacing ~ sqrt(4 pi / n) = 4.5 deg)."""
    max_range: float = 0.5
    """Rays stop here: beyond the camera's far range no stem point can see the target."""
    step_voxels: float = 0.33
    """Ray-marching step in voxels; a ray can miss only a voxel corner it clips by < 1/3 voxel."""
    skip_voxels: float = 1.5
    """Ignore the first voxels around the target (the target may sit on the leaf it inspects)."""
    max_goals: int = 400
    """Keep at most this many goal states (nearest to the start first when one is known)."""
    camera_candidates: bool = True
    """Beyond the paper: candidates are also the stem points within the camera's range of the
    target (plus the mount's offset), not only those a ray from the target meets first. The goal
    is the camera's view, and the camera stands 30 mm out and 50 mm ahead of the contact point:
    from the robot's own face of the stem it sees what no ray from the target reaches. Live on
    olea the explorer stood where its camera faced the unoccluded target while the paper's rays
    gave no goal state, and turned LEFT and RIGHT there until its patience ran out. False: the
    paper's rays only (the bench's rule check)."""
    max_camera_tests: int = 400
    """... of those, the occlusion test runs on at most this many (nearest the robot first)."""
    max_view_m: float = 0.30
    """Beyond the paper: a view counts only with the target at most this far from the camera.
    The live map holds what the camera has mapped, and a leaf near the far end of the D405's
    range is mapped late or not at all: on olea a view 0.44 m from the target passed the map's
    occlusion test while the simulator had a leaf 15 mm in front of the target. 0.30 is the
    explorer's ``view_far_m`` and covers the complete-map views of the paper's plants (monstera
    seed 1: 0.07-0.31 m). Not enough on olea seed 1, whose true views are all within 10 cm of a
    target among leaves: at 0.35 and 0.20 the planner still reached a view the simulator's truth
    refuses (the bench counts that as a failure). The rule check uses the camera's ``far``."""

    def check(self) -> None:
        self.require_positive("max_view_m", prefix="visibility.")
        if self.n_rays < 1 or self.max_goals < 1 or self.max_camera_tests < 1:
            raise ConfigError("visibility.n_rays, max_goals and max_camera_tests must be >= 1")
        self.require_positive("max_range", "step_voxels", prefix="visibility.")
        if self.skip_voxels < 0:
            raise ConfigError("visibility.skip_voxels must be >= 0")


@dataclass
class ExploreConfig(ConfigSection):
    """Exploring the mapped manifold while it holds no goal state, or none the robot can reach
    (beyond the paper, which stops): the robot moves to the reachable mapped state that scores
    best on a geometric proxy of the goal (``services/planner/explore.py``), so the camera maps
    what it needs. Replanned every step; it ends when a plan to a goal state exists."""

    max_steps: int = 600
    """Exploration budget per goal (actions); spent without a goal state: ``budget_exhausted``.
    0: off (the paper's stop)."""
    unmapped_point_goals: bool = True
    """Explore also for a point goal whose stem is not mapped yet (``not_yet_mapped``), by the
    contact point's distance to it. Measured on the dracaena mission (goal a quarter turn round
    the stem, 2 cores at load 10-12), one run each: exploring so stood 6 mm from the goal (by the
    simulator's truth), exploring to look at the goal stood 11 cm below it, standing and
    re-sending (False, as before) 18 cm; all three ended not reached, the live map's nearest stem
    voxel 10-14 mm from the goal (d_goal 10 mm): the map lacks the goal's side of the stem."""
    patience: int = 40
    """Explore actions in a row without the robot's own score improving by ``progress_m``:
    ``budget_exhausted`` (it does not wander about on a map that stopped growing)."""
    progress_m: float = 0.002
    """An improvement of the robot's score below this is not progress (SLAM jitter)."""
    radius_m: float = 0.6
    """Path length over the mapped manifold within which states are candidates (bounds the
    Dijkstra; the camera's 0.5 m range is as far as one new view reaches)."""
    margin_m: float = 0.004
    """A candidate must beat the robot's own score by this much to be worth moving to, and the
    previous step's target is kept unless a new one beats it by this much (hysteresis: two
    near-equal candidates cannot make the robot turn back and forth)."""
    view_near_m: float = 0.12
    """The viewing band: a camera nearer than this to the point it should look at scores the
    difference (the D405 sees from 7 cm, and at its near limit a stem patch beside the axis is
    at a grazing angle and out of the image's middle)."""
    view_far_m: float = 0.30
    """... and farther than this scores the excess (depth noise grows with range; the D405's
    useful range ends at 0.5 m). Inside the band only facing and occlusion count."""
    angle_weight_m: float = 0.05
    """Visibility goals: metres of score per radian between the camera's optical axis and the
    ray to the target (facing it is worth as much as 5 cm nearer per radian)."""
    occluded_m: float = 0.10
    """Visibility goals: score added where the segment from the camera to the target crosses
    mapped voxels (a leaf between them)."""

    def check(self) -> None:
        if self.max_steps < 0 or self.patience < 1:
            raise ConfigError("explore.max_steps must be >= 0 and explore.patience >= 1")
        self.require_positive("radius_m", prefix="explore.")
        if not (0 <= self.view_near_m < self.view_far_m):
            raise ConfigError("explore.view_near_m must be >= 0 and below explore.view_far_m")
        for name in ("progress_m", "margin_m", "angle_weight_m", "occluded_m"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ConfigError(f"explore.{name} must be a finite number >= 0")


@dataclass
class HorizonConfig(ConfigSection):
    """Receding-horizon execution (paper: "Receding Horizon Re-planning")."""

    action_duration_s: float = 0.3
    """Duration of one primitive: the paper's ~300 ms motion burst."""
    action_timeout_s: float = 5.0
    """No 'done' for the sent action within this long: the action failed."""
    map_stale_s: float = 10.0
    """No map update for this long while executing: stop, the map is stale."""
    pose_stale_s: float = 2.0
    """Waiting this long after 'done' without a newer pose counts as tracking lost."""
    max_steps: int = 2000
    """Give up after this many actions for one goal (a plan that never converges)."""
    approach_max_m: float = 0.25
    """The camera looks ahead along the stem and sees it only from ~10 cm in front of the body
    (the D405's 7 cm minimum range plus the mount), so at the start the robot stands on stem it
    has not mapped. When the start is off the map but mapped stem lies straight ahead along the
    body's heading within this distance, the robot climbs towards it (UP) instead of stopping.
    0 switches this off (the paper's behaviour: stop)."""
    approach_on_map_m: float = 0.01
    """... and it goes on until the contact point is this close to mapped stem (a hysteresis
    below ``search.max_start_offset``, where planning starts), so that the plan's first step
    does not leave the map again at once. Once on the map the robot plans until it is off the
    map again (beyond ``search.max_start_offset``): a Schmitt trigger, no DOWN/UP limit cycle."""
    approach_radius_m: float = 0.04
    """Mapped stem ahead counts as the robot's own stem when its axis (the manifold's heading
    there), extended back, passes within this distance of the contact point, or it lies this
    near the body's axis line (the body is pitched back by the ToF setpoint, ~10 deg, and a real
    stem leans and bends, which move the body's line off the stem as it goes)."""
    approach_patience: int = 8
    """Approach actions in a row without getting nearer the mapped stem (by 1 mm): the robot is
    not climbing (stalled, or the stem ahead is another one): stop, ``start_off_map``."""
    stuck_window: int = 3
    """No-progress detection: this many completed actions in a row with the same primitive that
    together moved the robot less than ``stuck_fraction`` of what they commanded make that
    primitive banned around where the robot stands (the planner tries another way)."""
    stuck_fraction: float = 0.25
    """... the fraction of the commanded travel (metres UP/DOWN, radians of the normal LEFT/RIGHT)."""
    stuck_max_bans: int = 4
    """After this many bans without the robot getting anywhere: ``action_failed``."""
    stall_ban_deg: float = 75.0
    """An action that ran and then failed (a motor stall: a knot above the torque limit under a
    wheel) bans its primitive around where the robot stands, for states whose normal is within
    this angle of the robot's, and the planner replans (it yaws round the knot) instead of
    stopping; counted with the no-progress bans against ``stuck_max_bans``. The wheels span about
    +-75 deg round the stem (the simulator's ``wheel_sector``, 1.3 rad). 0: stop at once, as before."""
    ahead_s: float = 0.3
    """Send the next action ahead (docs/planner.md, "Continuous motion"): when the running action's
    expected end is at most this far away, the newest pose captured during it is moved to the
    predicted end of the action and the next action is planned from there and queued in the
    bridge, so the robot keeps moving between steps instead of the paper's stop, perceive, plan
    (23 % of the time moving). Long enough for a pose (15 Hz, plus SLAM latency) and a plan to
    arrive before the motion ends; 0 switches it off (the paper's stop-and-go)."""
    docking_guard: float = 0.5
    """Before an UP that leads into a branch switch within ``docking_lookahead_m`` of path, the
    robot's own measured normal must pass the docking test at this fraction of ``search.epsilon``
    (the graph's test holds for map states, and the robot's start node may face up to
    ``search.max_start_angle_deg`` away from it); else it first yaws to face the branch
    (``services/planner/junction.py``). The margin covers the yaw creep of the climb still to
    come. 0 switches it off."""
    docking_lookahead_m: float = WHEEL_BASE_M + 0.05
    """... the path length ahead in which a switch counts: the upper wheels meet the branch a wheel
    base before the contact point reaches it, plus a few steps (one is sent ahead, and a crease
    spreads the switch over a few states)."""
    ahead_deadline_s: float = 0.5
    """An action sent ahead must start within this long after the running action's expected end,
    else the bridge drops it (its plan assumed the robot at that end, and the robot has stood
    since): the deadline_ns of the Action. Covers the bridge's done margin and link latency."""
    confirm_view: bool = True
    """A visibility goal is reached only on a map that holds a frame taken from the view itself
    (a map delta's ``frame_seq`` at or after the pose's): the live map holds only what the camera
    has seen, so a leaf between the view and the target is missing from it until the camera
    looks from there. Off: reached as soon as the current map says the target is seen."""

    def check(self) -> None:
        if self.stuck_window < 1 or self.stuck_max_bans < 1 or self.approach_patience < 1:
            raise ConfigError("horizon.stuck_window, stuck_max_bans and approach_patience must be >= 1")
        if not (0 <= self.stall_ban_deg <= 180):
            raise ConfigError(f"horizon.stall_ban_deg must be within [0, 180], got {self.stall_ban_deg}")
        if not (0 <= self.stuck_fraction < 1):
            raise ConfigError(f"horizon.stuck_fraction must be within [0, 1), got {self.stuck_fraction}")
        if self.approach_on_map_m < 0:
            raise ConfigError("horizon.approach_on_map_m must be >= 0")
        if self.docking_guard < 0 or self.docking_lookahead_m < 0:
            raise ConfigError("horizon.docking_guard and docking_lookahead_m must be >= 0")
        if self.approach_max_m < 0 or self.approach_radius_m <= 0:
            raise ConfigError("horizon.approach_max_m must be >= 0 and horizon.approach_radius_m > 0")
        if self.ahead_s < 0 or self.ahead_deadline_s <= 0:
            raise ConfigError("horizon.ahead_s must be >= 0 and horizon.ahead_deadline_s > 0")
        self.require_positive("action_duration_s", "action_timeout_s", "map_stale_s", "pose_stale_s",
                              prefix="horizon.")
        if self.max_steps < 1:
            raise ConfigError("horizon.max_steps must be >= 1")


@dataclass
class PlannerConfig(ConfigSection):
    """Everything the planner service reads."""

    manifold: ManifoldConfig = field(default_factory=ManifoldConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    camera: CameraViewConfig = field(default_factory=CameraViewConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    horizon: HorizonConfig = field(default_factory=HorizonConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    inspect: InspectConfig = field(default_factory=InspectConfig)
    """Inspection goals (``services/planner/inspect*.py``)."""
    resume_file: str = ""
    """Crash recovery (empty: off). The active goal is written here when it arrives and removed
    when it ends (reached, unreachable, cancelled); a planner that starts and finds the file
    takes the goal up again, waiting for a fresh pose and map like after any goal. So a planner
    killed mid-mission and restarted by the launcher carries on without the operator."""

    def check(self) -> None:
        """Nothing of its own: every section checks itself (``ConfigSection.validate``)."""
