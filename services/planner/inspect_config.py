"""Configuration of inspection goals (``services/planner/inspect*.py``, docs/planner.md section 9).

Kept apart from ``config.py`` so that the inspection modules import no more than they need;
``PlannerConfig.inspect`` holds one of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.config import ConfigSection
from common.errors import ConfigError


@dataclass
class InspectConfig(ConfigSection):
    """What "seen close enough" means, and how the planner picks views and stops.

    A surface element (surfel) counts as seen from a camera pose when it lies in the camera's
    field of view, between ``near_m`` and the range at which the smallest pest spans
    ``min_pixels`` pixels (``fx_px * min_pest_m / min_pixels``), faces the camera within
    ``max_incidence_deg``, and the segment to it crosses no mapped voxel."""

    fx_px: float = 215.3
    """Focal length in pixels of the image the detector sees: the D405 at 424x240, the bridge's
    default mode (``sim/camera.py``: 650 px at 1280x720, scaled). The inspection range scales
    with it: 1280x720 sees a 1 mm pest at 3 px from 22 cm, 424x240 from 7.2 cm."""
    min_pest_m: float = 0.001
    """The smallest pest of issue 25 (aphids, whitefly: 1 mm)."""
    min_pixels: float = 3.0
    """Pixels the smallest pest must span to be found."""
    sure_pixels: float = 6.0
    """A pest spanning this many pixels or more is found by one view for certain; at
    ``min_pixels`` with ``p_min_detect`` (linear between): a surfel seen only from the edge of the
    range stays uncertain, and a closer view of it still has gain."""
    p_min_detect: float = 0.5
    """... see ``sure_pixels``."""
    min_uncertainty: float = 0.05
    """A seen surfel whose pest-still-unfound probability is below this is done: no gain any more."""
    near_m: float = 0.023
    """Nearest range with valid depth, needed to place a detection in 3D: the D405's min-Z at
    424x240 (fx * 18 mm baseline / 167 px disparity window, ``sim/depth_model.py``)."""
    max_incidence_deg: float = 70.0
    """A surface seen more obliquely than this (angle between its normal and the ray to the
    camera) is foreshortened by more than cos 70 = 0.34: not counted as seen."""
    underside_min_tilt_deg: float = 15.0
    """A leaf voxel has an underside when its leaf plane is tilted less than 90 - this from the
    horizontal (its upward normal has z >= sin 15 deg); a near-vertical leaf has two flanks and no
    underside to shelter a pest."""
    normal_knn: int = 12
    """Leaf normals: PCA of the k nearest obstacle centroids (as the manifold's fallback)."""
    skip_voxels: float = 1.5
    """The ray to a surfel ignores this many voxels at the surfel's end (its own voxel and the
    leaf it lies on)."""
    step_voxels: float = 0.5
    """Ray-marching step, voxels."""
    coverage_target: float = 0.9
    """Default stop: this share of the target surface seen (a goal may set its own)."""
    budget_s: float = 600.0
    """Default time budget from the goal's arrival (a goal may set its own)."""
    radius_m: float = 0.08
    """Candidate views: states within this path length of the robot (one Dijkstra); only when
    none of them gains ``min_gain``, all reachable states. Near first: the camera passes nothing
    new on the way to a far view. Tuning scenes (simulated robot from s = 5 cm, ground-truth map at
    4 mm, at most 120 actions, one seed each, leaf undersides seen; the plain climb of as many
    actions: tomato 221-229, pepper 508-513): tomato-s0-lab-d405 219 at 0.4 m, 319 at 0.08 m;
    pepper-s0-lab-d405 191 and 212 (with ``view_roll_deg``). Single runs: treat as indicative."""
    max_candidates: int = 1500
    """At most this many candidate states are scored per selection (one per ``candidate_cell_m``
    cell and sign pair, the nearest by path first)."""
    candidate_cell_m: float = 0.004
    """Candidate thinning cell: neighbouring states see almost the same surfels."""
    cost_offset_m: float = 0.05
    """Utility = gain / (path length + this): a view next to the robot is not infinitely better
    than one a few steps away (the robot stands still at a cost too: the replanning)."""
    min_gain: int = 3
    """A view that would see fewer unseen surfels than this is worth nothing (noise, a corner)."""
    reselect_fraction: float = 0.5
    """The chosen view is kept, and only the path to it replanned, while its gain stays above
    this fraction of what it was when chosen and the map version is the same."""
    observe_move_m: float = 0.002
    """A measured pose updates the coverage when the camera moved this far (or turned
    ``observe_turn_deg``) since the last counted one: bounds the ray casting to once per step."""
    observe_turn_deg: float = 3.0
    """... see ``observe_move_m``."""
    view_roll_deg: float = 18.0
    """The best ``robust_top`` views are scored again as the mean over the state and the state
    rolled by +- this about its heading: the median error of the map's normal against the
    simulator's true one at 4 mm on the 6.5 mm tomato stem of tuning scene tomato-s0-lab-d405.
    Same tuning runs as ``radius_m``, at 0.08 m: tomato 88 undersides without it, 319 with it;
    pepper 219 and 212. 0: off."""
    robust_top: int = 24
    """... see ``view_roll_deg``."""
    tilt_window: int = 9
    """Predicted views tilt the camera by the median of the last this many measured tilts
    (``Inspector.learn_tilt``): the body pitch the ToF hold keeps turns the mount."""
    max_tilt_rad: float = 0.6
    """A measured tilt beyond this is a mislocated state (the wheels lose the stem at 0.45), ignored."""
    own_stem_m: float = 0.02
    """Predicted gains leave out stem surfels within this of the line through the candidate
    state's contact point along its heading, widened by tan ``view_roll_deg`` per metre along it
    (the stem it stands on: the mount cannot see it within the pest range,
    ``inspect._on_own_stem``); wider than the stems the robot climbs. 0: off."""
    explore_novel_m: float = 0.03
    """No reachable view gains: the inspection explores to a state whose predicted camera lies
    farther than this from every camera position booked so far (within it, a camera sees
    mostly what one booked saw: the pest range is 7.2 cm). None left: the plant is exhausted."""
    explore_range_m: float = 0.30
    """Exploring goes towards the state whose camera looks at the most open surface within this
    range (in view, facing it; no occlusion test), per cost: the camera maps well to 30 cm
    (``explore.view_far_m``), and nearing what it sees brings it into the pest range. Nothing open
    in view: the nearest novel state by path."""
    explore_cell_m: float = 0.01
    """Open surfels are pooled per cell of this size for the exploring score (weights summed):
    a coarse look-at proxy needs no voxel detail, and it bounds the camera-surfel pairs."""
    max_explore_candidates: int = 400
    """At most this many novel states (the nearest by path) are scored when exploring."""
    max_grid_cells: int = 64_000_000
    """The dense occupancy grid for ray casting is used up to this many cells (64 MB); a larger
    map bounding box falls back to the sorted voxel index (slower)."""

    @property
    def max_range_m(self) -> float:
        """Farthest range at which the smallest pest spans ``min_pixels``."""
        return self.fx_px * self.min_pest_m / self.min_pixels

    def check(self) -> None:
        for name in ("fx_px", "min_pest_m", "min_pixels", "near_m", "step_voxels", "budget_s", "radius_m",
                     "candidate_cell_m", "explore_range_m", "explore_cell_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"inspect.{name} must be a positive finite number, got {v!r}")
        if self.near_m >= self.max_range_m:
            raise ConfigError(f"inspect.near_m ({self.near_m:g} m) must be below the pest range "
                              f"fx_px * min_pest_m / min_pixels = {self.max_range_m:.4f} m")
        if not (0 < self.max_incidence_deg < 90) or not (0 <= self.underside_min_tilt_deg < 90):
            raise ConfigError("inspect.max_incidence_deg must be in (0, 90) and underside_min_tilt_deg in [0, 90)")
        if not (0 < self.coverage_target <= 1):
            raise ConfigError(f"inspect.coverage_target must be within (0, 1], got {self.coverage_target}")
        if not (self.sure_pixels > self.min_pixels) or not (0 < self.p_min_detect <= 1) \
                or not (0 <= self.min_uncertainty < 1):
            raise ConfigError("inspect.sure_pixels must exceed min_pixels, p_min_detect be within (0, 1] "
                              "and min_uncertainty within [0, 1)")
        if not (0 <= self.view_roll_deg < 90) or self.robust_top < 0:
            raise ConfigError("inspect.view_roll_deg must be within [0, 90) and robust_top >= 0")
        if self.tilt_window < 1 or not (0 <= self.max_tilt_rad <= math.pi / 2):
            raise ConfigError("inspect.tilt_window must be >= 1 and max_tilt_rad within [0, pi/2]")
        if self.normal_knn < 3 or self.max_candidates < 1 or self.min_gain < 1 or self.max_grid_cells < 1:
            raise ConfigError("inspect.normal_knn >= 3, max_candidates, min_gain, max_grid_cells >= 1")
        if self.max_explore_candidates < 1:
            raise ConfigError("inspect.max_explore_candidates must be >= 1")
        for name in ("skip_voxels", "cost_offset_m", "observe_move_m", "observe_turn_deg", "explore_novel_m",
                     "own_stem_m"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ConfigError(f"inspect.{name} must be a finite number >= 0, got {v!r}")
        if not (0 <= self.reselect_fraction <= 1):
            raise ConfigError("inspect.reselect_fraction must be within [0, 1]")
