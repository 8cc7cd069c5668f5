"""Configuration of the mapper: ``MapperConfig``, with the ``octree`` and ``fusion`` sections, on
the common ``ConfigSection`` base.

Resolved by ``common.config`` like every service: defaults here, then ``--config FILE``, then
``STEMBOT_MAPPER_<SECTION>__<FIELD>`` variables, then ``--set section.field=value``; each
section checks its own ranges in ``check()``. Every field says why it has its default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from common.config import ConfigSection
from common.depth_artifacts import DepthArtifactConfig
from common.errors import ConfigError
from services.semantics.mapper.noise import NoiseEstimateConfig
from services.semantics.mapper.temporal import TemporalConfig


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass
class OctreeConfig(ConfigSection):
    """The semantic OcTree and its Bayesian update.

    Log-odds are per occupied class relative to free (the reference class, fixed at 0). The
    defaults are OctoMap's sensor model (hit 0.7, miss 0.4, clamping 0.12 / 0.97), so a
    single-class tree makes exactly OctoMap's free/occupied decisions.
    """

    resolution: float = 0.003
    """Leaf voxel edge [m]. 3 mm: a 7 mm stem still spans two voxels, and the D405 depth noise
    at 7-30 cm (~0.5-2 mm) is below one voxel."""
    classes: tuple[str, ...] = ("traversable", "obstacle")
    """Occupied classes, in log-odds column order; free is the implicit reference class."""
    psi: float = _logit(0.7)
    """Added to the log-odds of the class that was hit (OctoMap's prob_hit 0.7 -> +0.847)."""
    phi: float = _logit(0.4)
    """Added to every other class on a hit, and to every class on a pass-through
    (OctoMap's prob_miss 0.4 -> -0.405). Must be < 0 < psi."""
    clamp_min: float = _logit(0.1192)
    """Lower clamp (-2.0): a voxel seen free many times can still become occupied quickly."""
    clamp_max: float = _logit(0.971)
    """Upper clamp (+3.5): a voxel seen occupied many times can still be cleared."""
    min_range: float = 0.03
    """Depth below this is ignored [m]: the D405 has no valid stereo depth closer than ~7 cm,
    shorter readings are artefacts of the robot's own body."""
    max_range: float = 0.5
    """Rays longer than this clear free space only up to max_range and add no hit [m]. The
    D405 is accurate to ~50 cm (the planner's camera.far and SLAM's max_range_m agree); farther
    returns are noise for a stem map and left stray voxels at 0.5-0.6 m."""
    free_margin: float = 0.0
    """A voxel is passed by a ray when the ray's depth exceeds the voxel centre's depth by this
    many voxel edges. 0: the ray reaches past the voxel centre (the endpoint voxel itself is
    never freed by its own scan, as in OctoMap)."""
    footprint_scale: float = 1.0
    """Width of a voxel's image footprint in units of its projected edge length. 1: the
    square footprint of the voxel face; larger frees more voxels near depth edges."""
    prior: float = -_logit(0.7)
    """Log-odds a voxel starts from when it is first observed (the occupancy prior, -psi = -0.85,
    p = 0.3: most of what a stem camera sees is free). With noise-weighted hits
    (``Scan.sigma_per_m2``) a hit adds ``w * psi``, ``w`` the chance that the surface lies in the
    hit voxel given the depth noise, so a voxel is occupied once its hits' weights sum to one
    certain hit: a sharp hit up close occupies in one scan, as in OctoMap; a far noisy one (w ~ 0.2
    at 2 voxels of noise) never alone, only with ~5 consistent ones. -2.0 (the lower clamp,
    2.4 certain hits: 3 scans even up close) is the accuracy-first choice (docs/mapper.md).
    0: OctoMap's model (``binary()``)."""
    free_sigma_k: float = 0.0
    """Free space is carved only up to ``z - free_sigma_k * sigma_z`` of each ray (with
    ``Scan.sigma_per_m2`` > 0), so a ray whose noise threw it behind its surface does not free
    that surface. 0: rays clear up to their endpoint, as OctoMap."""
    hit_chord: bool = True
    """Weigh a noisy hit by the chance that its surface lies on the ray's own chord through the
    hit voxel, from where the endpoint sits in it (``rays.chord_weight``): an endpoint that noise
    threw just past a voxel face counts little there, one in the middle of its voxel fully.
    False: as if every endpoint sat at its voxel's centre on a chord of one edge (``rays.hit_weight``)."""
    prune: bool = True
    """Collapse blocks of 8^3 voxels that all hold the same state into one node (OctoMap's
    pruning, at the level of one block): clamped free space costs 16 bytes per block."""
    max_blocks: int = 0
    """Memory bound: if > 0, blocks (8^3 voxels) beyond this count are evicted, least recently
    updated first. 0: no bound besides pruning."""
    free_level: int = 0
    """Coarse free-space mode: free space is decided per node of ``2^free_level`` voxels per edge
    (one test per node, at its centre's pixel, which a ray must reach past at the node's farthest
    leaf centre; all its leaves freed together) while hits stay exact per leaf. 0: every voxel is
    tested (exact, OctoMap's decisions). 1 (6 mm nodes at 3 mm): ~2x faster, >= 98 % of the exact
    mode's occupied voxels (docs/mapper.md, "Throughput against OctoMap")."""
    compiled: bool = True
    """Run the per-voxel pass-through test and the block update compiled (numba, when installed:
    the same answer, bit for bit, several times faster); False or without numba: numpy."""
    storage_dtype: str = "int16"
    """Log-odds of the tree's leaves: int16 fixed point in steps of about 2^-12 (psi a whole
    multiple of 32 steps, so the dyadic hit weights and the prior -psi sum exactly as in floats;
    within +-8) halves the memory of float32 (OctoMap holds one float per node, we a vector of K):
    the step is 100x under the smallest update (a hit of weight 1/32: 0.026), the sums are exact
    integers, and the deltas and snapshots carry the stored values as float32, so a replica is
    still bit-identical. "float32": the update in floats."""
    chunk_voxels: int = 1 << 16
    """Voxels updated per vectorised batch: big enough to amortise numpy's per-call cost, small
    enough to keep the temporaries in cache (64 Ki voxels ~ 1 MB per temporary)."""

    def __post_init__(self) -> None:
        self.classes = tuple(self.classes)

    def check(self) -> None:
        if not (0.0005 <= self.resolution <= 0.5):
            raise ConfigError(f"mapper resolution {self.resolution} m must be within 0.5 mm .. 0.5 m")
        if not self.classes or len(set(self.classes)) != len(self.classes) or "free" in self.classes:
            raise ConfigError(f"mapper classes {self.classes!r} must be distinct, non-empty, and not 'free'")
        if not (self.psi > 0 > self.phi):
            raise ConfigError(f"mapper needs psi > 0 > phi, got psi={self.psi} phi={self.phi}")
        if not (self.clamp_min < 0 < self.clamp_max):
            raise ConfigError("mapper needs clamp_min < 0 < clamp_max")
        if not (0 <= self.min_range < self.max_range):
            raise ConfigError("mapper needs 0 <= min_range < max_range")
        if not (self.prior <= 0 and self.free_sigma_k >= 0):
            raise ConfigError("mapper needs prior <= 0 and free_sigma_k >= 0")
        if self.storage_dtype not in ("int16", "float32"):
            raise ConfigError(f"mapper storage_dtype {self.storage_dtype!r} must be int16 or float32")
        if self.storage_dtype == "int16" and max(abs(self.clamp_min), abs(self.clamp_max), abs(self.prior)) > 7.9:
            raise ConfigError("mapper storage_dtype int16 holds log-odds within +-8: clamps and prior must fit")
        if not (0 <= self.free_level <= 2):
            raise ConfigError(f"mapper free_level {self.free_level} must be within 0..2 (nodes of 1..4 voxels)")
        if self.footprint_scale <= 0 or self.chunk_voxels < 512 or self.max_blocks < 0:
            raise ConfigError("mapper footprint_scale must be > 0, chunk_voxels >= 512, max_blocks >= 0")

    @classmethod
    def binary(cls, **kw: Any) -> "OctreeConfig":
        """One occupied class: the configuration that is compared with OctoMap."""
        kw.setdefault("prior", 0.0)
        return cls(classes=("occupied",), **kw)


@dataclass
class FusionConfig(ConfigSection):
    """How frames, poses and labels are matched and turned into observations."""

    class_map: dict[str, str] = field(default_factory=lambda: {"trunk": "traversable", "leaves": "obstacle"})
    """Segmenter class name -> map class. Unlisted classes (sky, light, wall, curtain, grate)
    only clear free space: the paper keeps just trunk and leaves masks."""
    min_confidence: float = 0.5
    """Labels below this confidence add no class hit. Each segmenter backend already gates its
    own output at its calibrated threshold (samclip at the paper's p > 0.90, geometric at 0.55,
    whose confident stem and leaf pixels sit at 0.7-0.8), so the mapper's gate is only a floor:
    at 0.9 it dropped every leaf pixel of the geometric backend and the planner saw no obstacles."""
    buffer_frames: int = 64
    """Frames kept while waiting for their pose and labels (2 s at 30 Hz; labels come at ~1 Hz
    in the paper but are matched by seq, so only frames with a pending label matter)."""
    buffer_meta: int = 256
    """Poses and labels kept while waiting for their frame."""
    store_max: int = 256
    """Observations (depth + map labels + pose) kept for re-integration after a loop closure:
    ~200 kB each at 424x240, 50 MB at most. When full, every other old one is dropped."""
    store_min_motion: float = 0.005
    """An observation is stored only if the camera moved this far [m] (or turned 5 deg) since
    the last stored one: the robot stands still between its 300 ms bursts."""
    artifacts: DepthArtifactConfig = field(default_factory=DepthArtifactConfig)
    """Stereo artifacts removed from each depth image before fusion (``common.depth_artifacts``):
    flying pixels at depth jumps, the pixels just behind an occluding edge, unsupported returns.
    A removed pixel's ray is dropped entirely (no hit, no free space): its depth says nothing
    reliable about where the ray ended. Without it the flying pixels between a leaf and a wall
    inside the range were fused as leaf hits, far from any surface."""
    noise: NoiseEstimateConfig = field(default_factory=NoiseEstimateConfig)
    """The disparity noise sigma_d is measured from consecutive posed frames
    (``services/semantics/mapper/noise.py``) and replaces ``artifacts.subpixel_sigma_px`` (the
    prior) in the jump test and the hit limit: the same sensor model, calibrated by its data."""
    smooth: bool = True
    """Average each kept pixel with its neighbours on the same surface before fusion: the
    uncorrelated part of the stereo noise drops by up to 1/9 in variance; no pair across a jump mixes."""
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    """Each kept pixel is averaged with the previous frames' fused depth of the same surface point,
    moved into this camera by the poses (``temporal.py``): the stereo noise is independent from
    frame to frame but mostly correlated within one, so only time averages it away; far leaves
    then land in their voxel instead of a shell 2-3 sigma thick. A pixel that the previous view
    contradicts (a mixed depth at an edge) is left out of the frame. ``temporal.max_frames=0``: off."""
    noise_weighted_hits: bool = True
    """Each hit is weighted by the chance that its surface lies in the hit voxel given the stereo
    noise at its depth, ``w = erf(resolution / (2 sqrt(2) sigma_z))``, ``sigma_z = z^2 sigma_d / (f B)``
    with the measured ``sigma_d`` (the inverse sensor model in docs/mapper.md): one far noisy hit
    cannot occupy a voxel, many consistent ones do. False: every hit counts fully (OctoMap)."""
    max_hit_sigma_voxels: float = 1.0
    """A pixel adds a class hit only where the noise of its depth, ``sigma_z / sqrt(n)`` with
    ``sigma_z = z^2 sigma_d / (f B)`` and ``n`` the views the temporal filter averaged into it, is at
    most this many voxel edges; other pixels only clear free space. Why: an occupancy map has no
    negative evidence behind a surface, so every hit that the noise throws behind it stays and the
    surface thickens. 1: the noise fits the voxel (chosen on the tuning scenes, docs/mapper.md).
    0.74 is where the surface lies in the hit voxel more likely than not (``erf(res / (2 sqrt(2)
    sigma)) >= 1/2``): the accuracy-first setting, 0.06-0.22 mm lower means on the tuning scenes,
    but a map of few views keeps hardly any far leaf (olea over 6 frames: none). 0: no limit."""

    def check(self) -> None:
        if not (0.0 <= self.min_confidence <= 1.0):
            raise ConfigError("min_confidence must be within 0..1")
        if not self.max_hit_sigma_voxels >= 0:
            raise ConfigError("max_hit_sigma_voxels must be >= 0 (0: no limit)")
        if self.buffer_frames < 1 or self.buffer_meta < 1 or self.store_max < 2:
            raise ConfigError("buffer sizes must be >= 1 and store_max >= 2")


@dataclass
class MapperConfig(ConfigSection):
    """Everything the mapper service reads: the tree, the fusion, and the service around them."""

    octree: OctreeConfig = field(default_factory=OctreeConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    delta_dtype: str = "float32"
    """Log-odds dtype on the wire: float32 is exact (a replica is bit-identical); float16
    halves the bytes at ~1e-3 error."""
    snapshot_every: int = 0
    """If > 0, also publish a full delta (the whole map) every this many fusions, so a consumer
    that lost deltas heals without a query. 0: consumers query ``map/snapshot`` on a gap."""
    resume_file: str = ""
    """Crash recovery (empty: off). The whole map (a ``MapSnapshot``, free voxels included) is
    written here at the first fusion and then every ``resume_every_s`` while fusing (to a temporary file, then renamed), and a
    mapper that starts and finds the file starts from that map, in a new epoch: restarted
    mid-mission it would otherwise hold only what the camera sees from where the robot stands,
    and the planner found the goal cut off from the robot on that map."""
    resume_every_s: float = 3.0

    def check(self) -> None:
        if self.snapshot_every < 0:
            raise ConfigError("snapshot_every must be >= 0")
        if not self.resume_every_s > 0:
            raise ConfigError("resume_every_s must be > 0")
        if self.delta_dtype not in ("float32", "float16"):
            raise ConfigError("delta_dtype must be float32 or float16")
        missing = set(self.fusion.class_map.values()) - set(self.octree.classes)
        if missing:
            raise ConfigError(f"class_map targets {sorted(missing)} are not map classes {self.octree.classes}")

