"""SLAM service configuration: one dataclass per concern, two presets, resolved in one place.

Every section derives from ``common.config.ConfigSection`` (its own ``check()``, nested sections
checked by ``validate()``), as every service's config does. The D405's range comes from
``common.d405``; the camera mount is not a setting here: it arrives with each frame
(``Frame.T_body_camera``, from ``common.robot_geometry``).

Every length is in metres and scales with the sensing range. The default preset (``d405``) is
for the RealSense D405 at 7-50 cm on a plant stem; ``room`` is the same pipeline with every length
scaled for 1-3 m indoor data (the living-room sequence, TUM RGB-D). Resolution order (see
``resolve_config``): preset, then a TOML/JSON file, then ``STEMBOT_SLAM_<FIELD>`` /
``STEMBOT_SLAM_<SECTION>__<FIELD>`` variables, then ``--set section.field=value``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from common import d405
from common.config import ConfigSection, load_config, require_one_of
from common.errors import ConfigError
from services.slam.odometry import OdometryConfig
from services.slam.pin.config import PinConfig, d405_pin_config, room_pin_config
from services.slam.start_pose import StartConfig

ENV_PREFIX = "STEMBOT_SLAM_"


@dataclass(frozen=True)
class PreprocessConfig(ConfigSection):
    """Depth image -> point cloud."""

    min_range_m: float = d405.NEAR_M
    """Closer depth is dropped: the D405's stereo matching is unreliable there (``d405.NEAR_M``)."""
    max_range_m: float = d405.FAR_M
    """Farther depth is dropped: depth error grows with z^2 and background beyond the plant
    (walls) would dominate the point count (``d405.FAR_M``)."""
    pixel_stride: int = 2
    """Back-project every n-th pixel in both directions. At 424x240 a stride of 2 still leaves
    ~4 samples per 4 mm voxel at 20 cm, so the voxel grid, not the stride, sets the density."""
    voxel_m: float = 0.004
    """Voxel size of the registration source cloud: about a quarter of the thinnest stem diameter
    (7 mm stems keep >= 2 voxels across) and above the D405's ~1 mm depth noise at 20 cm."""
    max_source_points: int = 3000
    """Cap on the registration source (a fixed-seed uniform subset above it): a close leaf can fill
    the view with >5000 voxels, which costs time without adding constraint."""
    mask_artifacts: bool = False
    """Drop the pixels ``common.depth_artifacts`` flags before back-projection: the far side of
    every depth jump (flying pixels between a leaf and the wall or curtain behind it, and the
    half-covered background beside it) and returns no neighbour confirms, from the D405's
    baseline and disparity noise. Off by default: it helped the tuning scenes with many flying
    pixels (``d405_rough``) and hurt those with the ``d405`` profile (docs/slam.md)."""
    map_voxel_m: float = 0.0025
    """Voxel size of keyframe clouds (the model registered against): finer than the source so each
    source point finds a neighbour on the surface, not a voxel centre up to half a voxel off."""

    def check(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(f"need 0 <= preprocess.min_range_m < max_range_m, got {self.min_range_m}, "
                              f"{self.max_range_m}")
        if self.pixel_stride < 1 or self.voxel_m <= 0 or self.map_voxel_m <= 0:
            raise ConfigError("preprocess.pixel_stride must be >= 1 and voxel sizes positive")


@dataclass(frozen=True)
class RegistrationConfig(ConfigSection):
    """Frame-to-model Gauss-Newton registration (point-to-plane or GICP) with a robust kernel."""

    method: str = "point_to_plane"
    """'point_to_plane' (residual along the model normal) or 'gicp' (plane-to-plane, Mahalanobis)."""
    max_iterations: int = 30
    """Gauss-Newton iterations at most (it stops earlier once a step is below the converge_*
    thresholds, so easy frames cost the same). A live mission on two cores processes only every
    second or third frame, and a turn round the stem at full speed is then 0.15-0.25 rad between
    processed frames: 15 iterations stopped short of the minimum there and the error grew turn
    by turn (a recorded dracaena mission replayed through the frames the live SLAM had
    processed: ATE 8.0 mm at 15, 0.65 mm at 30; every frame: 0.47 / 0.41 mm, 33 ms / frame)."""
    max_correspondence_m: float = 0.012
    """Correspondences farther than this are rejected. At 30 frames/s the robot moves < 1 mm per
    frame, so the prediction is rarely more than a few mm off; 12 mm is three source voxels."""
    kernel_m: float = 0.003
    """Geman-McClure scale: residuals much larger than this get little weight (outliers, leaf
    edges with mixed pixels). About the D405 depth noise plus half a voxel."""
    point_sigma_m: float = 0.001
    """Nominal per-point residual standard deviation; weighs the data against the motion prior."""
    noise_ref_depth_m: float = 0.15
    """Depth at which ``point_sigma_m`` and ``kernel_m`` hold; a point farther away has
    ``(z / noise_ref_depth_m)^2`` times both (depth noise grows with z^2), so its residual counts
    with 1/z^4 weight (``registration.noise_scale``). 0: every point alike. A wall 0.4 m behind
    the plant fills half the view with points 4-7x noisier than the stem's, partly correlated:
    weighted alike, they tilted the pose. 0.15 m (the D405's ~0.6 mm at 424x240) beat 0.2 m on
    the tuning scenes (docs/slam.md)."""
    prior_sigma_translation_m: float = 0.01
    """Constant-velocity prior: standard deviation of the per-frame translation prediction error.
    Weak against thousands of points, but it holds the directions the geometry leaves free."""
    prior_sigma_rotation_rad: float = 0.05
    converge_translation_m: float = 5e-5
    """Stop when a step moves less than this (and less than ``converge_rotation_rad``): 0.05 mm
    is a twentieth of the D405's depth noise at 20 cm; smaller steps only chase noise (halves
    the iterations at equal or better ATE on the simulated climbs)."""
    converge_rotation_rad: float = 5e-4
    degenerate_floor: float = 0.0
    """Per-point information (``degeneracy``'s normalised eigenvalue) that noisy normals give a
    direction the geometry does not fix; each direction's data is discounted by it
    (``registration.discount_degenerate``), so the motion prior decides where the view is
    degenerate. 0: off. Set from ``tracking.degeneracy_min_eigenvalue`` for the commanded-motion
    prior (``odometry.discount_degenerate``), the one prior that observes the slide."""
    normal_neighbours: int = 10
    """Neighbours for normal / covariance estimation of the model."""
    num_threads: int = 1

    def check(self) -> None:
        require_one_of("registration.method", self.method, ("point_to_plane", "gicp"))
        if (self.max_iterations < 1 or self.max_correspondence_m <= 0 or self.kernel_m <= 0
                or self.point_sigma_m <= 0):
            raise ConfigError("registration needs max_iterations >= 1 and positive lengths")
        if self.degenerate_floor < 0:
            raise ConfigError(f"registration.degenerate_floor must be >= 0, got {self.degenerate_floor}")


@dataclass(frozen=True)
class TrackingConfig(ConfigSection):
    """When a registration is not trusted (state ``lost``)."""

    min_inliers: int = 150
    min_inlier_ratio: float = 0.35
    """Fraction of source points with a correspondence; below this the frame mostly sees
    something the model does not contain (or the pose is far off)."""
    residual_jump: float = 3.0
    """Lost when the residual exceeds this many times its running average."""
    residual_max_m: float = 0.004
    """Absolute residual ceiling (robust RMS): a good D405 registration is ~1-2 mm."""
    degeneracy_min_eigenvalue: float = 0.003
    """Floor on the smallest eigenvalue of the normalised point-to-plane Hessian (information per
    point in the worst-observed direction, ``registration.degeneracy``). A bare cylinder leaves
    translation along and rotation about its axis unconstrained: ~0.002 with D405 noise, and the
    simulated 20 mm bench stem scores 0.0003-0.0027; plant views score 0.05-0.2 and the ficus's
    bare trunk with a leaf in range 0.004-0.07. 0.003 separates the two."""
    max_correction_m: float = 0.03
    """A registration that moves the pose farther than this from the constant-velocity prediction
    is a jump, not motion (the robot moves ~1 mm per frame)."""
    max_correction_rad: float = 0.35
    max_speed_m_s: float = 0.15
    """The camera's top speed (climbing 15 mm/s; a full-rate turn, 1.25 rad/s, swings the lens
    ~5 cm from the stem axis at ~60 mm/s; the simulator's turning climbs reach ~0.11 m/s). A
    constant-velocity prediction cannot be off by more than the change of velocity times the
    time since the last tracked frame, so a registration
    that moves the pose more than ``correction_floor_m + 2 max_speed_m_s dt`` from it (at most
    ``max_correction_m``) slid into a wrong basin: at 30 frames/s that is 15 mm, where a frame
    seeing only a wall and a string once jumped 28 mm, became a keyframe and took the map along."""
    correction_floor_m: float = 0.005
    """The part of the correction bound that does not scale with time: registration noise and
    the error of the velocity estimate."""
    velocity_window_s: float = 0.2
    """The constant-velocity prediction's velocity is the motion between registered frames this
    far apart (at 30 frames/s six): a single frame's registration noise is a fair share of the
    robot's ~0.5-2 mm per frame, and a coasted stretch runs on that velocity."""
    coast_max_s: float = 0.5
    """Without commanded motion (offline data, no ``robot/state``), a frame that cannot be
    registered or whose registration is not trusted is carried by the constant-velocity
    prediction for up to this long since the last registered frame (reported ``ok``, reason
    "coasting ..."; never a keyframe), then ``lost``. A leaf nearer than 7 cm blanks the view for
    a few tenths of a second while the robot moves on at its commanded speed: 0.5 s at 15 mm/s
    is 7.5 mm of travel, which a velocity error of a tenth of the speed turns into < 1 mm."""


@dataclass(frozen=True)
class KeyframeConfig(ConfigSection):
    """Keyframes and the local map made of them."""

    translation_m: float = 0.015
    """New keyframe after this much motion: ~5 % of the working range, so consecutive keyframes
    overlap by > 80 % at 20-30 cm."""
    rotation_rad: float = 0.17
    """... or after this much rotation (10 deg, about an eighth of the horizontal field of view,
    ``d405.HFOV_DEG``)."""
    local_map_keyframes: int = 8
    """The model is the union of the newest keyframes (a sliding window)."""
    min_overlap: float = 0.6
    """... or when fewer of the frame's points than this share find the model (its inlier
    ratio): the view is turning to geometry the map does not hold (a wall or a post coming
    into view as the robot turns), and waiting for the motion threshold let the ratio fall
    below ``tracking.min_inlier_ratio`` (0.35) first, a loss no relocalisation could end,
    because the map never held the new view."""

    def check(self) -> None:
        if self.local_map_keyframes < 1:
            raise ConfigError("keyframes.local_map_keyframes must be >= 1")
        if not 0 <= self.min_overlap <= 1:
            raise ConfigError(f"keyframes.min_overlap must be within [0, 1], got {self.min_overlap}")


@dataclass(frozen=True)
class LoopConfig(ConfigSection):
    """Loop closure: candidate by proximity, verification by registration, pose-graph optimisation."""

    enabled: bool = True
    radius_m: float = 0.04
    """Candidate keyframes lie within this distance of the new keyframe (after drift)."""
    max_angle_rad: float = 0.8
    """... and look in a direction within this angle (the views must overlap)."""
    min_keyframe_gap: int = 10
    """Only keyframes at least this many keyframes older: newer ones are in the local map."""
    max_candidates: int = 2
    min_inlier_ratio: float = 0.5
    max_residual_m: float = 0.003
    max_correction_m: float = 0.04
    submap_keyframes: int = 2
    """Candidate's neighbours on each side merged into the verification target."""
    odometry_sigma_translation_m: float = 0.002
    """Pose-graph weights: odometry edges between keyframes ..."""
    odometry_sigma_rotation_rad: float = 0.01
    loop_sigma_translation_m: float = 0.001
    """... and loop edges, tighter: registered against an overlapping keyframe, not chained."""
    loop_sigma_rotation_rad: float = 0.005
    optimiser_iterations: int = 10
    publish_min_correction_m: float = 0.001
    publish_min_correction_rad: float = 0.0035
    """A closed loop is published (``slam/trajectory``, a new epoch) only when it moved some
    keyframe at least this far (or turned it 0.2 deg) from the pose its consumers last got.
    Every published trajectory makes the mapper re-integrate its stored observations (seconds
    on two cores, no map deltas meanwhile); a robot that turns in place closes a "loop" with
    each new keyframe, each correcting by a fraction of a millimetre. Smaller corrections stay
    in the keyframes and go out with the next one that counts."""

    def check(self) -> None:
        if self.publish_min_correction_m < 0 or self.publish_min_correction_rad < 0:
            raise ConfigError("loop.publish_min_correction_m and loop.publish_min_correction_rad must be >= 0")


@dataclass(frozen=True)
class RelocalisationConfig(ConfigSection):
    """Recovery after ``lost``: register against stored keyframes."""

    candidates: int = 4
    """Keyframes tried per frame: the last trusted one and those nearest to the last trusted pose."""
    max_correspondence_m: tuple[float, ...] = (0.04, 0.02, 0.01)
    """Coarse-to-fine gates: the pose may be centimetres off after a lost stretch."""
    min_inlier_ratio: float = 0.5
    max_residual_m: float = 0.003
    resume_attempts: int = 15
    """After a restart with a saved local map (``resume_file``): frames (1 s at 15 Hz) that may
    fail to relocalise against it before it is dropped and a new map starts at the saved pose."""

    def check(self) -> None:
        if not self.max_correspondence_m:
            raise ConfigError("relocalisation.max_correspondence_m needs at least one gate")


@dataclass(frozen=True)
class SlamConfig(ConfigSection):
    """Everything the SLAM service needs. ``backend`` picks an entry of ``backend.BACKENDS``."""

    backend: str = "fast"
    preset: str = "d405"
    """Name of the preset the sections started from (``d405`` or ``room``); informational."""
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    relocalisation: RelocalisationConfig = field(default_factory=RelocalisationConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    """Command odometry from ``robot/state`` as the motion prior (``services/slam/odometry.py``):
    it carries tracking across views whose geometry is degenerate (a bare stem)."""
    pin: PinConfig = field(default_factory=d405_pin_config)
    """Settings of the ``pin`` backend (``services/slam/pin/config.py``), typed like every other
    section (``--set pin.voxel_m=0.005``); the preset picks its scale."""
    initial_pose: tuple[float, ...] = ()
    """World pose of the first tracked camera frame: 16 numbers, row-major 4x4 (empty: identity,
    so the world frame is the first camera frame). A mission puts the robot's nominal start here
    (plant base at the origin, z up), at the body pitch ``start.nominal_pitch_rad``."""
    start: StartConfig = field(default_factory=StartConfig)
    """The first frame's pose measured from the ToF (``services/slam/start_pose.py``): the
    nominal ``initial_pose`` pitched to the body pitch at the first frame."""
    resume_file: str = ""
    """Crash recovery (empty: off). The service writes its latest trusted pose here (every
    trusted frame, at most 10 times a second) and the tracking window's points next to it
    (``<resume_file>.map.npz``, at every keyframe). When it starts and the files exist it starts
    from that pose instead of ``initial_pose`` and relocalises its first frame against the saved
    points, so the new trajectory stays in the old map's frame even though the robot finished
    its queued motion (up to ~1 s) after the last saved pose; the planner sends nothing while
    SLAM is down or lost and the bridge holds the motors stopped after the queued motion. Both
    files are written atomically and fsynced; a failed write (a full disk) is logged and the
    service goes on; a torn, empty or non-rigid file is ignored with a warning (a fresh start)."""

    def check(self) -> None:
        """The top-level fields (each section checks its own)."""
        require_one_of("preset", self.preset, PRESETS)
        if self.initial_pose and (len(self.initial_pose) != 16 or abs(self.initial_pose[15] - 1.0) > 1e-9):
            raise ConfigError("initial_pose must be 16 numbers of a 4x4 rigid transform (row-major)")


def d405_config() -> SlamConfig:
    """The robot's configuration: D405 at 7-50 cm on a plant stem (the dataclass defaults)."""
    return SlamConfig()


def room_config() -> SlamConfig:
    """Room-scale configuration (1-3 m indoor RGB-D such as ICL-NUIM living room, TUM RGB-D).

    Lengths are the D405 ones scaled by ~10 (the range grows from ~0.25 m to ~2.5 m); the
    motion prior and keyframe spacing are scaled likewise because a hand-held camera moves
    centimetres, not millimetres, per frame.
    """
    return SlamConfig(
        preset="room",
        preprocess=PreprocessConfig(min_range_m=0.3, max_range_m=4.0, pixel_stride=2,
                                    voxel_m=0.04, map_voxel_m=0.025, max_source_points=3000),
        registration=RegistrationConfig(max_correspondence_m=0.12, kernel_m=0.03,
                                        point_sigma_m=0.01, prior_sigma_translation_m=0.1,
                                        prior_sigma_rotation_rad=0.1, converge_translation_m=5e-4,
                                        noise_ref_depth_m=0.0),
        tracking=TrackingConfig(residual_max_m=0.04, max_correction_m=0.3, max_correction_rad=0.5,
                                max_speed_m_s=1.5, correction_floor_m=0.05),
        keyframes=KeyframeConfig(translation_m=0.15, rotation_rad=0.2),
        loop=LoopConfig(radius_m=0.4, max_residual_m=0.03, max_correction_m=0.4,
                        odometry_sigma_translation_m=0.02, loop_sigma_translation_m=0.01),
        relocalisation=RelocalisationConfig(max_correspondence_m=(0.4, 0.2, 0.1),
                                            max_residual_m=0.03),
        pin=room_pin_config(),
    )


PRESETS: dict[str, Callable[[], SlamConfig]] = {"d405": d405_config, "room": room_config}


def preset_config(name: str) -> SlamConfig:
    """The named preset ('d405' or 'room')."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ConfigError(f"unknown SLAM preset {name!r}; known: {', '.join(PRESETS)}") from None


def resolve_config(preset: str | None = None, file: str | None = None,
                   overrides: Mapping[str, Any] | None = None,
                   env: Mapping[str, str] | None = None) -> SlamConfig:
    """Preset, then a TOML/JSON file, then ``STEMBOT_SLAM_*`` variables, then ``overrides``
    (dotted keys, ``{"preprocess.voxel_m": "0.005"}``), via ``common.config.load_config``.
    ``STEMBOT_SLAM_PRESET`` in the environment picks the preset when ``preset`` is not given."""
    env = os.environ if env is None else env
    name = preset or env.get("STEMBOT_SLAM_PRESET") or "d405"
    env = {k: v for k, v in env.items() if k != "STEMBOT_SLAM_PRESET"}
    return load_config(SlamConfig, file=file, env_prefix=ENV_PREFIX, overrides=overrides,
                       env=env, base=preset_config(name))
