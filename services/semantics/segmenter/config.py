"""Configuration of the segmenter: ``SegmenterConfig``, with a section per backend, on
the common ``ConfigSection`` base.

Resolved by ``common.config`` like every service's (defaults here, then a file, then
``STEMBOT_SEGMENTER_*`` variables, then ``--set`` flags), e.g.
``--set segmenter.backend=samclip --set segmenter.samclip.weights_dir=/w`` or
``STEMBOT_SEGMENTER_SEGMENTER__GEOMETRIC__MAX_DEPTH_M=0.4``. The camera mount defaults come from
``common.robot_geometry``, the stereo noise and range from ``common.d405``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common import d405
from common.config import ConfigSection
from common.errors import ConfigError
from common.robot_geometry import MOUNT_OUT_M, MOUNT_TILT_RAD, MOUNT_UP_M


@dataclass
class OwnStemConfig(ConfigSection):
    """How the robot's own stem is found and followed (``own_stem.py``)."""

    #: look for the robot's own stem at all (off for cameras not on the robot)
    enabled: bool = True
    #: the camera mount (``common.robot_geometry``): tilt [rad] and offset [m] of the D405
    mount_tilt_rad: float = MOUNT_TILT_RAD
    mount_offset_m: tuple[float, float, float] = (MOUNT_OUT_M, 0.0, MOUNT_UP_M)
    #: climbable radii [m] (5-33 mm stems, with margin for a pixel lost at each silhouette edge)
    min_radius_m: float = 0.0018
    max_radius_m: float = 0.0175
    #: the seed (the tube's lowest row) must be nearer than this [m]: the stem the robot stands
    #: on enters the image's bottom edge a few centimetres away (the mount's 3 cm offset; the
    #: body's pitch on its ToF hold moves it to ~8 cm, so the depth is not predicted exactly)
    seed_max_depth_m: float = 0.20
    #: the seed's run may lie this far [px] beside the contact line's column: a vine winding
    #: round its string or a bent stem leaves the straight line within the first centimetres
    seed_reach_px: float = 30.0
    #: ... and at most this far [m] at its depth: a bend or a winding leaves the line by a few
    #: millimetres at the bottom edge; a petiole or a twig crossing the view further away can
    #: lie as many pixels beside it, but centimetres off
    seed_reach_m: float = 0.008
    #: at most this many candidate seeds are tried, nearest to the contact line's column first
    max_seed_candidates: int = 4
    #: within the seed rows a candidate's run may lie this far [px] from its column (it leans)
    seed_follow_px: float = 6.0
    #: pixels without depth count as part of a row's run up to this far [px] from a measured one
    max_dropout_px: int = 3
    #: ... in a run with more than this many pixels without depth per pixel with depth; a run
    #: mostly measured keeps its unmeasured pixels (``restrict_dropouts``)
    max_unmeasured: float = 1.0
    #: rows at the bottom of the image in which the seed must be found
    seed_rows: int = 40
    #: gaps in a row's run up to this wide [px] are closed where nothing in them lies behind the
    #: run (a string or tendril in front of the stem; ``bridge_occluders``)
    max_bridge_px: int = 10
    #: relative depth change between consecutive tracked rows that ends the tube (an occluder)
    max_row_depth_step: float = 0.06
    #: the run's width may grow per row by this fraction plus 2 px; wider runs (a leaf or petiole
    #: joining, a stake touching in the image) are clipped to the tube
    max_width_growth: float = 0.08
    #: rows the tube coasts (straight on, unmarked) behind an occluder before it is given up
    max_gap_rows: int = 15
    #: a stem-like part not connected to the own stem, within this angle of its axis [deg] and
    #: more than 2 radii plus ``support_min_gap_m`` beside it, is a support (stake, post, string)
    support_max_angle_deg: float = 12.0
    support_min_gap_m: float = 0.005
    #: supports are judged only beside a tube this many rows long: the robot's own stem runs from
    #: the bottom edge far up the image, a leaf or twig crossing the bottom of another view does not
    support_min_tube_rows: int = 45
    #: elongation 1 - l2/l1 of a support's points: a stake or post is straight over the view; a
    #: piece of it between two leaves is still three times as long as wide (1 - 1/9 = 0.89)
    support_min_elongation: float = 0.8
    #: a tube shorter than this many rows is not taken for the own stem: the robot's stem runs
    #: from the bottom edge far up the image, a leaf or twig crossing the bottom of another view
    #: rarely does
    min_tube_rows: int = 20
    #: the tube ends where it is narrower than this half-width [px]: too few pixels to follow
    #: (coasting over such rows instead took the tube of olea's inspection views into other
    #: branches: traversable IoU 0.85 -> 0.78)
    min_half_width_px: float = 1.5
    #: the tube's depth further up is predicted from the inverse depth along its rows
    #: (``_Tube.expected_depth``; off: each row is compared with the last row's depth)
    depth_trend: bool = True
    #: seed rows without any depth take the contact line's depth from the mount for the radius
    seed_depth_from_mount: bool = True

    def check(self) -> None:
        if not 0 < self.min_radius_m < self.max_radius_m:
            raise ConfigError("segmenter.geometric.own_stem: need 0 < min_radius_m < max_radius_m")
        self.require_positive("seed_max_depth_m", "max_row_depth_step", prefix="segmenter.geometric.own_stem.")

@dataclass
class GeometricConfig(ConfigSection):
    """The weight-free default backend: colour indices for plant, depth geometry for stem.

    Defaults are chosen for the D405 at 424x240 and for stems of 7-33 mm diameter; the curvature
    and thickness figures below were read off simulated frames of all four presets (seeds 0-1)
    and are evaluated on other seeds.
    """

    #: depth range used by the geometry [m]: the D405 sees from ~2 cm at 424x240 (7 cm at
    #: 1280x720) to 50 cm, where its noise (sigma_z grows with z^2) swamps a stem's curvature
    min_depth_m: float = 0.02
    max_depth_m: float = d405.FAR_M
    #: ball radius for thin stems [m]: just above the thinnest stem radius (3.5 mm)
    small_radius_m: float = 0.004
    #: ball radius of the main curvature cue [m]: inside every climbable stem thicker than
    #: 7 mm radius, and large enough (~50 voxel centroids) to average the depth noise
    middle_radius_m: float = 0.008
    #: voxel size for each scale as a fraction of its radius: ~4 voxels per radius keeps the cost
    #: per ball constant and samples surfaces uniformly (not with the perspective's bias)
    voxel_fraction: float = 0.25
    #: stereo depth noise model sigma_z = z^2 sigma_d / (f B), the D405's (``common.d405``). The geometry is trusted fully up to ``max_depth_noise_m`` of
    #: noise and not at all beyond twice that: the sag of the thickest stem within the middle
    #: ball is only 0.75 r^2 / (8 R) = 0.4 mm, so beyond ~2 mm of noise colour decides alone
    stereo_baseline_m: float = d405.BASELINE_M
    disparity_sigma_px: float = d405.SUBPIXEL_SIGMA_PX
    max_depth_noise_m: float = 0.001
    #: parts (one colour, near-constant thickness) with fewer pixels than this are decided by
    #: colour alone: a median over fewer pixels is noise
    min_part_pixels: int = 30
    #: curvature [1/m] above which a surface counts as a cylinder. Stems measure 55-110 /m at
    #: 8 mm (1/R is 60-290); flat blades scatter around 0 with a spread of ~25 /m; V-folded
    #: blades reach ~50 /m along their crease
    min_stem_curvature: float = 30.0
    #: linearity (l1 - l2) / l1 at the middle radius that marks a thin stem (narrower than that
    #: ball): thin stems measure 0.6-0.95 there, round blobs and wide blades 0.1-0.4
    min_thin_linearity: float = 0.5
    #: curvature per unit of log-odds [1/m]
    curvature_scale: float = 8.0
    #: cap of the geometric log-odds either way: the curvature says "a cylinder", not which
    #: one, so it must not outvote the size and colour terms
    max_geometry_logodds: float = 4.0
    #: half-width [px] below which a part has too few voxels across for a curvature: the
    #: geometry's vote fades in from this to twice this width (colour decides thinner parts)
    min_width_px: float = 3.0
    #: climbable radius range [m] as measured by the part thickness: 7-33 mm stems, so
    #: 3.5-16.5 mm radius; a 36 mm moss pole is not one. The margin below is wide because a thin
    #: stem far away loses a pixel to each occlusion edge and measures as little as 1.5 mm
    min_stem_radius_m: float = 0.0012
    max_stem_radius_m: float = 0.0165
    #: green cylinders thinner than this are petioles (obstacles), not herbaceous stems [m]
    min_green_stem_radius_m: float = 0.006
    #: ExG - ExR threshold of foliage; between bark (<= -0.14) and pale olive leaves (>= -0.02)
    exgr_offset: float = -0.06
    #: HSV saturation below which a pixel is grey, not plant (walls, pots, grates, floors)
    min_saturation: float = 0.15
    #: log-odds the colour adds for a bark-coloured part, and removes for a green one: bark is
    #: strong evidence of a stem; green only weak evidence of a leaf (herbaceous stems are green)
    bark_weight: float = 2.0
    green_weight: float = 1.0
    #: mean HSV saturation above which a brown part is soil, peat or a moss pole, not bark:
    #: bark is a greyish brown (part means 0.21-0.27 in the simulator), peat and coir 0.35
    max_bark_saturation: float = 0.30
    #: relative depth jump between neighbouring pixels that marks an occlusion edge (and its
    #: flying pixels); edges never join two regions
    depth_edge_ratio: float = 0.03
    #: occlusion-edge pixels first take the label of the most confident neighbouring plant
    #: pixel whose depth agrees with theirs, growing this many pixels (then, as before, of the
    #: most confident neighbour): across a jump, a stem's label spread onto the stake behind it
    edge_fill_by_depth_px: int = 3
    #: smallest stem region kept [m^2 of surface]: a 7 mm stem seen over 1 cm; smaller blobs are
    #: curled leaf margins or noise
    min_stem_area_m2: float = 7e-5
    #: confidence given to plant pixels that have no depth (colour alone decides them)
    colour_only_confidence: float = 0.7
    #: pixels whose winning class probability stays below this are left unlabelled (255)
    min_confidence: float = 0.55
    #: the robot's own stem, found from the camera mount and followed up the image (``own_stem.py``)
    own_stem: OwnStemConfig = field(default_factory=OwnStemConfig)
    #: log-odds added to a part that mostly lies on the own stem: continuity with the stem the
    #: robot stands on outweighs every colour term (a green stem is as climbable as bark)
    own_stem_logodds: float = 8.0
    #: where the own stem is in view, stem-like parts beside it and parallel to it, not connected
    #: to it, are supports (stake, post, string: ``own_stem.supports_beside``), not stems
    own_stem_supports: bool = True
    #: where no own stem is found with each pixel's bark/green class, it is looked for again with
    #: the class judged over this window [px] (it flickers on a stem of an in-between colour;
    #: 1: no second look). Off by default: 7 takes the tuning peppers s1/s10 from 0.39 to 0.53
    #: traversable IoU, but finds stems in olea's inspection views (paper test 0.852 -> 0.843)
    colour_class_window_px: int = 1
    #: plant-coloured pixels without depth are stem only where they continue a stem found with
    #: depth (off: colour alone decides them, as before issue 20)
    colour_stem_needs_depth: bool = True
    #: how far [px] such a continuation may reach from the stem seen in depth: a stereo
    #: shadow band or a dropout along a stem is a few pixels wide; a bark-coloured wall without
    #: depth that touches a stem in the image is much wider and must not become stem
    max_colour_growth_px: int = 6
    #: plant-coloured regions without depth thinner than a stem at the far end of the range are
    #: stems beyond it (as before issue 20). On: the paper presets' inspection views need it
    #: (olea traversable IoU 0.85 with it, 0.77 without: tests/segmenter/test_sim_iou.py); off
    #: is better on the crop climbs (tuning crops, tomato 0.53 instead of 0.36), where a wall
    #: or a post beyond the range, seen through gaps in the leaves, is a sieve of thin pieces
    far_colour_stems: bool = True
    #: ... and, on the robot's own climb, only where they fill at least this fraction of their
    #: region with its small gaps closed, or border plant seen in range: a stem beyond the range
    #: is a solid line, a wall's or curtain's colour speckle a sieve (0: no such test). Tuned on
    #: the tuning tomatoes against olea's paper test (0.8: olea 0.78; 0.3: olea 0.852)
    far_stem_min_fill: float = 0.3
    #: ... judged only beside an own-stem tube this many rows long (the robot's own climb; in
    #: inspection views, olea's far twigs are as sparse as a wall's speckle)
    far_stem_min_tube_rows: int = 20
    #: ... and there kept only where they continue a stem seen in range or the own stem: a plant is
    #: one connected body, a curtain's stripe or a wall's speckle beyond the range is not. Off by
    #: default: with ``min_trunk_area_m2`` = 1.5e-5 it takes the tuning crops' mean traversable IoU
    #: per scene from 0.378 to 0.398, but drops olea's far twigs (paper test 0.851 -> 0.815)
    far_stem_needs_stem: bool = False
    #: trunk regions smaller than this [m^2] (pixels without depth counted at ``max_depth_m``,
    #: their largest size in range) are relabelled by colour (0: no such test). 1.5e-5, a 5 mm
    #: stem seen over 3 mm, drops a wall's colour speckle: tuning crops 0.356 -> 0.378 mean
    #: traversable IoU per scene, but olea's climb 0.932 -> 0.930, so it is off by default
    min_trunk_area_m2: float = 0.0

    def depth_sigma_m(self, z_m, fx: float):
        """Stereo depth noise [m] at depth ``z_m`` for focal length ``fx`` [px]."""
        return d405.depth_sigma_m(z_m, fx, self.stereo_baseline_m, self.disparity_sigma_px)

    def check(self) -> None:
        self.require_positive("stereo_baseline_m", "disparity_sigma_px", prefix="segmenter.geometric.")
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ConfigError(f"segmenter.geometric: need 0 <= min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}")
        if not 0 < self.small_radius_m < self.middle_radius_m:
            raise ConfigError(f"segmenter.geometric: need 0 < small_radius_m < middle_radius_m, got "
                              f"{self.small_radius_m}, {self.middle_radius_m}")
        if not 0.05 <= self.voxel_fraction <= 1.0:
            raise ConfigError(f"segmenter.geometric.voxel_fraction: need 0.05-1, got {self.voxel_fraction}")
        if self.min_part_pixels < 1:
            raise ConfigError(f"segmenter.geometric.min_part_pixels: need >= 1, got {self.min_part_pixels}")
        if not 0 <= self.min_stem_radius_m < self.max_stem_radius_m:
            raise ConfigError("segmenter.geometric: need 0 <= min_stem_radius_m < max_stem_radius_m")
        if self.curvature_scale <= 0:
            raise ConfigError("segmenter.geometric.curvature_scale: need > 0")
        if not 0.0 <= self.min_confidence < 1.0:
            raise ConfigError(f"segmenter.geometric.min_confidence: need 0-1, got {self.min_confidence}")


DEFAULT_TEMPLATES: tuple[str, ...] = (
    "a photo of {}.",
    "a close-up photo of {}.",
    "a photo of the {} of a plant.",
    "a cropped photo of {}.",
)
# prompts per vocabulary class: the paper's single words, said the way a photo caption says them
DEFAULT_CLASS_PROMPTS: tuple[str, ...] = (
    "leaves", "a trunk", "the sky", "a light", "a wall", "a curtain", "a grate",
)


@dataclass
class SamClipConfig(ConfigSection):
    """The paper's backend: SAM proposes masks, CLIP names each mask against the vocabulary."""

    #: local directory holding the two checkpoints (nothing is ever downloaded)
    weights_dir: str = ""
    #: SAM architecture (segment-anything registry name: vit_b, vit_l, vit_h) and its checkpoint
    sam_model_type: str = "vit_b"
    sam_checkpoint: str = "sam_vit_b_01ec64.pth"
    #: open_clip architecture and its checkpoint file (laion/CLIP-ViT-B-32-laion2B-s34B-b79K)
    clip_model: str = "ViT-B-32"
    clip_checkpoint: str = "open_clip_pytorch_model.bin"
    #: "auto" picks CUDA when torch sees a GPU
    device: str = "auto"
    #: SAM automatic mask generator: a 16x16 prompt grid (SAM's default is 32x32) is 4x faster and
    #: still finds stems at the D405's close range, where they are tens of pixels wide
    points_per_side: int = 16
    points_per_batch: int = 64
    pred_iou_thresh: float = 0.86
    stability_score_thresh: float = 0.92
    min_mask_region_area: int = 50
    #: the paper's gate: trunk and leaves masks count only if CLIP's probability exceeds it
    gate: float = 0.90
    #: crop margin around a mask's box, as a fraction of the box size, so CLIP sees some context
    crop_margin: float = 0.1
    #: fill pixels outside the mask with grey so CLIP classifies the mask, not its neighbours
    mask_background: bool = True
    templates: tuple[str, ...] = DEFAULT_TEMPLATES
    class_prompts: tuple[str, ...] = DEFAULT_CLASS_PROMPTS

    def check(self) -> None:
        if not 0.0 < self.gate < 1.0:
            raise ConfigError(f"segmenter.samclip.gate: need 0-1, got {self.gate}")
        if self.points_per_side < 1:
            raise ConfigError("segmenter.samclip.points_per_side: need >= 1")
        if not self.templates or any("{}" not in t for t in self.templates):
            raise ConfigError("segmenter.samclip.templates: each template needs a '{}' for the class prompt")
        if len(self.class_prompts) != 7:
            raise ConfigError("segmenter.samclip.class_prompts: one prompt per vocabulary class (7)")


@dataclass
class SegmenterBackendConfig(ConfigSection):
    """Which backend, and the settings of each (only the chosen one is used)."""

    backend: str = "geometric"
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    samclip: SamClipConfig = field(default_factory=SamClipConfig)

    def check(self) -> None:
        from services.semantics.segmenter.registry import BACKENDS

        if self.backend not in BACKENDS:
            raise ConfigError(f"segmenter.backend {self.backend!r} is unknown; known: {', '.join(BACKENDS)}")


@dataclass
class SegmenterConfig(ConfigSection):
    """The segmenter process: its backend and how often it labels."""

    segmenter: SegmenterBackendConfig = field(default_factory=SegmenterBackendConfig)
    #: most labels per second: the paper maps at 1 Hz; the geometric backend labels a 424x240
    #: frame in well under 0.2 s on two cores, so 5 Hz keeps the map fresh while the robot moves
    max_rate_hz: float = 5.0
    #: encode the index image as PNG on the wire (lossless, ~20x smaller for label images)
    png_index: bool = True

    def check(self) -> None:
        self.require_positive("max_rate_hz")
