"""Configuration of the pest detector: ``DetectorConfig``, with a section per backend and one
for the fusion, on the common ``ConfigSection`` base.

Resolved by ``common.config`` like every service's (defaults, file, ``STEMBOT_DETECTOR_*``
variables, ``--set`` flags), e.g. ``--set detector.backend=model --set detector.model.path=/m.pt``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from common import d405
from common.config import ConfigSection, require_one_of
from common.errors import ConfigError


@dataclass
class KindSize(ConfigSection):
    """What a class looks like in metres: body length range, and for a colony its largest extent."""

    body_mm: tuple[float, float]
    group_mm: float  # longest extent of a group (a colony of small bodies; = body for loners)
    min_elongation: float = 1.0  # length / width of one body

    def check(self) -> None:
        if not 0 < self.body_mm[0] <= self.body_mm[1] or self.group_mm <= 0 or self.min_elongation < 1:
            raise ConfigError(f"pest size {self}: need 0 < body_mm[0] <= body_mm[1], group_mm > 0 "
                              "and min_elongation >= 1")


@dataclass
class StereoNoiseConfig(ConfigSection):
    """The stereo depth noise sigma_z = z^2 sigma_d / (f B) the detector allows for; the
    defaults are the D405's (``common.d405``)."""

    SECTION: ClassVar[str] = ""  # the section's dotted key, for error messages

    stereo_baseline_m: float = d405.BASELINE_M
    disparity_sigma_px: float = d405.SUBPIXEL_SIGMA_PX

    def depth_sigma_m(self, z_m, fx: float):
        """Depth noise at ``z_m`` for focal length ``fx`` (pixels)."""
        return d405.depth_sigma_m(z_m, fx, self.stereo_baseline_m, self.disparity_sigma_px)

    def check(self) -> None:
        self.require_positive("stereo_baseline_m", "disparity_sigma_px", prefix=self.SECTION)


@dataclass
class BlobConfig(StereoNoiseConfig):
    """The weight-free default: small blobs whose colour stands out of the surface around them,
    whose size in millimetres (pixels x depth / focal length) fits a pest kind.

    Colour figures are CIE L*a*b* units (perceptual, so they hold under any renderer's or
    camera's white balance); sizes are the issue's figures for each kind, widened by the
    quantisation of one pixel at the measured depth."""

    SECTION: ClassVar[str] = "detector.blob."

    #: the surroundings' colour is a median over a window this wide at ``near_m``, in metres on
    #: the surface: wider than twice the widest pest body (a 60 mm caterpillar is 8.4 mm thick),
    #: so the median is the leaf's, not the pest's
    background_mm: float = 20.0
    near_m: float = 0.05
    #: colour difference (Delta E, CIE76) from the surroundings that marks a pest pixel: leaf
    #: veins and texture stay within ~10, shading changes slowly and the median follows it
    min_delta_e: float = 18.0
    #: depth range the detector trusts [m]; beyond ``max_depth_m`` a 2 mm aphid is under 1 px
    min_depth_m: float = 0.02
    max_depth_m: float = 0.40
    #: a blob needs this many pixels (fewer are noise whatever their colour)
    min_pixels: int = 2
    #: pixels of pixel quantisation allowed on each measured size
    size_slack_px: float = 1.5
    #: the kinds' sizes (issue 25): aphids 1-3 mm in colonies, whitefly 1-2 mm, beetles 5-7 mm,
    #: caterpillars 10-60 mm long and about a seventh as thick
    aphid: KindSize = field(default_factory=lambda: KindSize((1.0, 3.0), 20.0))
    whitefly: KindSize = field(default_factory=lambda: KindSize((1.0, 2.0), 20.0))
    beetle: KindSize = field(default_factory=lambda: KindSize((5.0, 7.0), 7.0))
    caterpillar: KindSize = field(default_factory=lambda: KindSize((10.0, 60.0), 60.0, 3.0))
    #: colour families, relative to the surroundings (a whitefly under a leaf is in the leaf's
    #: shade, so absolute lightness says little): white and black are grey (chroma at most
    #: ``grey_max_chroma``) and lighter / darker than the surroundings by ``min_lightness_step``;
    #: yellow is a share of the blob's pixels with a yellow hue and chroma (a beetle's stripes
    #: make its mean a dull olive)
    grey_max_chroma: float = 22.0
    min_lightness_step: float = 12.0
    yellow_hue_deg: tuple[float, float] = (60.0, 105.0)
    yellow_min_chroma: float = 35.0
    yellow_min_share: float = 0.25
    #: green (aphids, caterpillars): a mean hue in this range and at least this chroma, more
    #: saturated than leaves and bark (docs/detector.md, "Settings"); a blob of no family is no pest
    green_hue_deg: tuple[float, float] = (105.0, 160.0)
    green_min_chroma: float = 30.0
    #: a green blob taller than an aphid colony lying on a curved blade can be (``aphid_max_height_mm``
    #: or ``bump_noise_sigmas`` depth sigmas) or slender (length / width >= the caterpillar's
    #: ``min_elongation``) is a caterpillar or nothing
    aphid_max_height_mm: float = 5.0
    #: a pest sits inside one surface: the ring round a blob must be this share valid depth and
    #: span at most ``ring_max_spread_mm`` plus the blob's own size in depth (leaf edges
    #: against the room or against a leaf behind fail this)
    ring_min_valid: float = 0.8
    ring_max_spread_mm: float = 6.0
    #: the ring is a band round the blob half its length wide, at most ``ring_widths`` of its
    #: widths (the surface beside a slender body, not the room beyond its ends)
    ring_widths: float = 2.0
    #: ... and one colour: this share of it within ``min_delta_e`` of its median colour (a blob
    #: along the boundary of a dark and a light surface has a two-coloured ring)
    ring_min_uniform: float = 0.7
    #: caterpillars are found by shape in depth (they are leaf-green): a tube lying on a surface
    #: stands out of it by about its own thickness; the surface is a grey closing of the depth
    #: over ``background_mm``. Height / width must lie within this range
    bump_min_mm: float = 1.0
    bump_noise_sigmas: float = 4.0
    bump_height_per_width: tuple[float, float] = (0.35, 2.0)
    #: blobs of one small kind closer than this on the surface [mm] are one colony
    colony_link_mm: float = 8.0
    #: a blob of a colony kind longer than one body is a clump of touching bodies, which is
    #: roundish: one more slender than this (length / width) is a surface's edge or a stripe
    clump_max_elongation: float = 3.0
    #: a blob within this many pixels of a caterpillar is a part of it (a patch of its skin)
    part_margin_px: int = 2
    #: detections below this confidence are dropped
    min_confidence: float = 0.7

    def size(self, kind: str) -> KindSize:
        return getattr(self, kind)

    def check(self) -> None:
        super().check()
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ConfigError("detector.blob.min_depth_m and max_depth_m: need 0 < min < max")
        self.require_positive("min_delta_e", "background_mm", "near_m", prefix="detector.blob.")
        if not 0 <= self.min_confidence < 1:
            raise ConfigError(f"detector.blob.min_confidence: need 0-1, got {self.min_confidence}")


@dataclass
class ModelConfig(ConfigSection):
    """A detection model from a local file: a TorchScript module (``torch.jit.save``) taking a
    float tensor 1x3xHxW (RGB, 0-1) and returning an Nx6 tensor of x0, y0, x1, y1, score, class
    index; its class names in ``classes`` (or a ``<path>.classes.json`` list beside it)."""

    path: str = ""
    classes: tuple[str, ...] = ()
    device: str = "cpu"
    min_score: float = 0.5

    def check(self) -> None:
        if not 0 <= self.min_score <= 1:
            raise ConfigError(f"detector.model.min_score: need 0-1, got {self.min_score}")


@dataclass
class FusionConfig(StereoNoiseConfig):
    """Detections to 3D pests: a new detection joins the pest of its class within ``gate_sigma``
    of its combined position uncertainty (stereo depth noise, pose error, size), else starts a
    new one."""

    SECTION: ClassVar[str] = "fusion."

    #: SLAM pose error per view [m] (drift between the views of one pest, and the box centre's
    #: offset from the group's centroid are added per detection from its size)
    pose_sigma_m: float = 0.004
    gate_sigma: float = 3.0
    #: confidence a pest needs to be reported; views combine as independent evidence
    min_confidence: float = 0.5
    #: ... and a pest seen in one frame only: a weaker single view waits for a second view
    #: (on the tuning split, pests seen in two frames were right 97 in 98 times, single views
    #: below 0.9 one time in two)
    single_view_confidence: float = 0.9

    def check(self) -> None:
        super().check()
        if self.gate_sigma <= 0 or self.pose_sigma_m < 0:
            raise ConfigError("fusion.gate_sigma must be > 0 and fusion.pose_sigma_m >= 0")
        for name in ("min_confidence", "single_view_confidence"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"fusion.{name}: need 0-1, got {getattr(self, name)}")


@dataclass
class DetectorBackendConfig(ConfigSection):
    """Which backend, and the settings of each (only the chosen one is used)."""

    backend: str = "blob"
    blob: BlobConfig = field(default_factory=BlobConfig)
    model: ModelConfig = field(default_factory=ModelConfig)

    def check(self) -> None:
        from services.semantics.detector.registry import BACKENDS

        require_one_of("detector.backend", self.backend, BACKENDS)
        if self.backend == "model":  # refused with the config, before any bus is opened
            if not self.model.path:
                raise ConfigError("detector.model.path: the model backend needs a local TorchScript file "
                                  "(x0 y0 x1 y1 score class per row); nothing is downloaded")
            if not Path(self.model.path).is_file():
                raise ConfigError(f"detector.model.path: no model file at {self.model.path}")


@dataclass
class DetectorConfig(ConfigSection):
    """The detector process: its backend, how often it runs, and the fusion of its detections."""

    detector: DetectorBackendConfig = field(default_factory=DetectorBackendConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    #: most frames a second; the blob backend takes a few ms per 424x240 frame
    max_rate_hz: float = 5.0
    #: how long a frame waits for its pose (``slam/pose`` of the same seq) before it is not fused
    pose_wait_s: float = 2.0

    def check(self) -> None:
        self.require_positive("max_rate_hz")
        if self.pose_wait_s < 0:
            raise ConfigError(f"pose_wait_s: need >= 0, got {self.pose_wait_s}")
