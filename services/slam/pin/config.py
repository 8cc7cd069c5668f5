"""Settings of the PIN-SLAM-style backend, scaled from PIN-SLAM's own ratios.

PIN-SLAM (Pan et al., T-RO 2024) is tuned for LiDAR (neural-point voxel 0.4 m at up to 80 m) and,
in its RGB-D configuration, for Replica rooms (voxel 0.05 m at 0.5-5 m). Almost every length it
uses is a fixed ratio of the neural-point voxel ``v`` (Replica config: surface samples within
+-0.6 v, sigmoid sigma 0.2 v, samples behind the surface to 2 v, registration source voxel 1.2 v,
input voxel 0.4 v). This module keeps those ratios and picks ``v`` for the sensor:

- ``d405`` (the robot): ``v = 6 mm``, ~1/40 of the 7-50 cm range's middle as Replica's 5 cm is
  of a room's. The D405's noise at the far leaves (2-5 mm at 35-50 cm) stays below ``v``, so
  each neural point averages several rays; a 7 mm stem still has neural points on its visible
  half. The input and registration voxels (1.6 mm, 5 mm) are set by the pixel density and the
  registration's point budget, not by ``v``; the residual kernel is 0.5 v (measured, see
  ``kernel_m``). ``v = 4 mm`` was the first choice; it fitted each far point to one or two noisy
  rays and doubled the Dracaena ATE (docs/slam-pin.md, round 3).
- ``room`` (1-3 m indoor data such as the ICL-NUIM living room): ``v = 4 cm``, ~1/60 of the mid
  range and close to PIN-SLAM's Replica 5 cm, with the ratios of the first D405 tuning.

Where the ratio would drop below the sensor noise, the noise wins (sigma is never below the
noise at mid range, else the BCE labels of the surface band are pure noise). Every length field
is given in metres; ``scaled(v)`` builds a config for any voxel from the ratios.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common.config import ConfigSection
from common.errors import ConfigError


@dataclass(frozen=True)
class PinConfig(ConfigSection):
    """PIN-style backend settings. Lengths in metres; see the module docstring for the ratios."""

    # -- map ---------------------------------------------------------------------------------
    voxel_m: float = 0.006
    """Neural-point voxel: at most one neural point per voxel (PIN-SLAM ``voxel_size_m``).
    6 mm, ~1/40 of the D405's mid range as PIN-SLAM's Replica 5 cm is of a room's: the far
    leaves' noise (2-5 mm at 35-50 cm) averages over several rays per point. 4 mm fitted each
    point to one or two noisy rays (bench Dracaena / Olea, 30 frames, mean of three seeds:
    1.04 / 0.64 mm at 4 mm, 0.57 / 0.59 mm at 6 mm with ``kernel_m`` 0.5 v)."""
    feature_dim: int = 8
    """Length of each neural point's latent feature (PIN-SLAM: 8)."""
    knn: int = 6
    """Neighbours interpolated per query, inverse-distance weighted (PIN-SLAM: 6)."""
    min_neighbours: int = 2
    """A query with fewer neural points in its 3x3x3 voxel neighbourhood has no SDF (it lies
    outside the mapped band)."""
    hidden_dim: int = 64
    """One hidden layer of 64 (PIN-SLAM's geometric decoder)."""
    local_radius_m: float = 0.6
    """Local map: neural points within this distance of the sensor (~1.2x the maximum range, as
    PIN-SLAM's local map radius is about its LiDAR range)."""
    local_travel_m: float = 0.5
    """... and updated within this much travelled distance (PIN-SLAM's travel-distance window):
    ground seen long ago stays out of tracking, so a revisit is a loop closure, not a silent
    fight between a drifted map and the current scan."""

    # -- samples along rays ----------------------------------------------------------------
    input_voxel_m: float = 0.0016
    """Scan points are voxel-filtered to this before sampling (0.4 v, Replica's 0.02 / 0.05)."""
    surface_range_m: float = 0.0036
    """Surface samples lie within +-this of the measured depth along the ray (0.6 v)."""
    surface_samples: int = 3
    free_samples: int = 1
    """Free-space samples in front of the surface, between ``free_begin_ratio`` of the depth and
    the surface band."""
    free_begin_ratio: float = 0.95
    """Free samples start at this share of the depth: at 30 cm they fill the 11 mm in front of the
    band. A sample with fewer than ``min_neighbours`` neural points near it has no
    SDF and drops out of the loss, and neural points sit only on surfaces: from PIN-SLAM's 0.3 of
    the depth, 18 % of the free samples of an Olea frame reached the loss against 90 % of those
    behind (95 % at 0.95: 80 %). The band was then pressed from behind only, and the learnt
    surface sat 0.2 mm in front of the true one (median SDF of the next frame's points at their
    true pose, Olea, map built at the true poses: -0.22 mm at 0.3, 0.00 at 0.95, -0.02 with
    every 5th frame mapped). Each mapped
    frame added that offset to the trajectory as a lag along the view. docs/slam-pin.md, round 4."""
    behind_samples: int = 1
    behind_m: float = 0.012
    """Samples behind the surface reach this far past the band (2 v)."""
    sigma_m: float = 0.0012
    """BCE on sigmoid(SDF / sigma): the label band's width (0.2 v; D405 noise at ~20 cm)."""
    loss_range_ref_m: float = 0.25
    """Range weighting of the mapping loss: samples of rays longer than this count
    ``(ref / d) ** loss_range_power`` relative to nearer ones (far rays carry more depth noise;
    PIN-SLAM weighs its loss by range too, ``dist_weight_scale``). 0 turns it off. With the
    registration's range weights and the decoder frozen after 5 frames: bench Dracaena / Olea
    30 frames, mean ATE of three seeds 4.96 / 1.69 mm -> 1.04 / 0.64 mm (docs/slam-pin.md);
    without the registration weights it lost track once."""
    loss_range_power: float = 2.0
    eikonal_weight: float = 0.2
    """Weight of (|grad SDF| - 1)^2 on surface samples (PIN-SLAM Replica ``weight_e``)."""

    # -- training --------------------------------------------------------------------------
    map_every_frames: int = 5
    """Map (new points, samples, Adam steps) when this many frames have come since the last
    mapped one, and at every keyframe (PIN-SLAM ``mapping_freq_frame``); frames in between are
    only registered (lost frames map nothing but count). Every mapped frame also writes its own
    pose error into the map, and the next frames register against that. With the free samples
    from 0.3 of the depth (a surface biased towards the camera, see ``free_begin_ratio``), bench
    Dracaena / Olea, 120 frames, mean of three seeds: every frame 0.92 / 0.74 mm, every 3rd
    0.56 / 0.70, every 10th 0.48 / 0.62, keyframes only 0.47 / 0.60 (fast backend 0.51 / 0.50).
    Without that bias mapping more often pays again: every 10th 0.47 / 0.49, every 5th
    0.47 / 0.48 (five seeds each), every 3rd 0.54 / 0.48 (three); over 30 frames every 5th is best on all three
    plants (docs/slam-pin.md, round 4)."""
    iterations: int = 8
    """Adam steps per frame (PIN-SLAM: 15-20 on a GPU; fewer on a CPU, with a replay pool the
    map still sees every region many times)."""
    first_iterations: int = 200
    """Adam steps on the first frame: the map must be good before the second frame registers
    (100 -> 300 steps took single-frame registration error from 1.75 to 1.19 mm on the
    simulated Dracaena climb; 200 is the measured compromise, ~6 s of CPU once)."""
    batch_size: int = 3072
    new_sample_fraction: float = 0.2
    """Share of each batch drawn from the newest frame; the rest comes from the replay pool
    (PIN-SLAM Replica: 4000 of 16384, 0.24). Half the batch from the newest frame let the map
    follow each frame's pose error (bench climb, Dracaena 30 frames: ATE 11 mm at 0.5, 5.1 mm
    at 0.2 with the other settings as now)."""
    samples_per_frame: int = 40000
    """Samples kept per frame (pool and new-frame batches), drawn at random from all rays: about
    all of them at 212x120 (~8000 mapped points x 5). At 4 mm voxels and 35-50 cm range each
    neural point sees only one or two rays, so keeping 8192 left most points with a couple of
    samples and the SDF reproduced single-pixel noise (single-frame registration error 1.19 ->
    0.67 mm; bench Dracaena ATE 41 -> 11 mm)."""
    eikonal_samples: int = 512
    """Surface samples per step that also get the Eikonal term (a double backward pass)."""
    learning_rate: float = 0.03
    freeze_decoder_after: int = 1
    """The decoder trains on the first mapped frames only, then only features do (PIN-SLAM freezes
    it so that old features stay meaningful and the map does not drift with the decoder). Every
    frame registered against a decoder that still moves carries the move into the trajectory:
    with the first frame's ``first_iterations`` steps the decoder is done after one frame (bench,
    30 frames, 6 mm voxel, mean of three seeds, Dracaena / Olea / Monstera: 0.57 / 0.59 / 0.47 mm
    frozen after 5, 0.46 / 0.58 / 0.31 after 1; at 4 mm, 10 -> 5 had taken Dracaena from 1.22 to
    1.04 mm)."""
    pool_capacity: int = 1_000_000
    """Replay samples kept (~29 bytes each): ~25 frames of ``samples_per_frame`` (PIN-SLAM: 2e7
    on a GPU)."""

    # -- registration ----------------------------------------------------------------------
    source_voxel_m: float = 0.005
    """The scan is downsampled to this for registration (1.2 v)."""
    max_source_points: int = 3000
    range_weight_ref_m: float = 0.25
    """Range weighting of the registration residuals: a source point at depth z > this counts
    ``(ref / z) ** range_weight_power`` relative to the nearer ones (stereo depth noise grows as
    z^2, its variance as z^4; the weights are normalised to mean 1, so the data keeps its weight
    against the motion prior). 0 turns it off. 0.25 m: where the D405 noise (~1 mm at 25 cm at
    424x240) passes a quarter voxel; 0.2 and 0.15 lean on the few stem points and lost the Olea
    climb's lateral direction (ATE 6.9 / 96 mm)."""
    range_weight_power: float = 4.0
    map_max_range_m: float = 0.0
    """Only scan points up to this depth are mapped (0: all, up to the preprocess range); every
    point is still registered where the map reaches it. Off: 0.35 m helped Olea (1.84 -> 0.85 mm)
    but hurt Dracaena (1.11 -> 3.2 mm), whose near view has too little structure of its own."""
    max_iterations: int = 50
    """LM iterations at most (PIN-SLAM: 50)."""
    lm_lambda: float = 1e-4
    """Levenberg-Marquardt damping on the diagonal of the normal matrix."""
    kernel_m: float = 0.003
    """Geman-McClure scale on the SDF residual, w = (k^2 / (k^2 + r^2))^2: half a voxel (PIN-SLAM:
    one voxel on noise-free Replica; at 6 mm, 0.375 v gave Dracaena / Olea 0.66 / 0.62 mm, 0.5 v
    0.57 / 0.59, 0.67 v 0.56 / 0.60)."""
    kernel_grad: float = 0.55
    """Geman-McClure scale on the gradient anomaly |grad| - 1 (sqrt of PIN-SLAM's 0.3)."""
    min_grad_norm: float = 0.4
    max_grad_norm: float = 2.5
    """Queries whose SDF gradient norm is outside this range are not valid (off the learnt band)."""
    point_sigma_m: float = 0.0015
    """Per-point residual standard deviation, weighing the data against the motion prior."""
    prior_sigma_translation_m: float = 0.01
    prior_sigma_rotation_rad: float = 0.05
    converge_translation_m: float = 2e-5
    converge_rotation_rad: float = 5e-5
    """Stop when a step is below both (5 um at 20 cm for the rotation): smaller steps are noise."""
    min_valid_points: int = 100
    min_valid_ratio: float = 0.2
    """Lost when fewer source points than this (count, share) get a valid SDF (PIN-SLAM: 0.2)."""
    max_residual_growth: float = 1.1
    """Lost when the mean |SDF| grows by more than this ratio in one LM step (PIN-SLAM: 1.1)."""
    max_residual_m: float = 0.0018
    """Lost when the final robust RMS SDF exceeds this (PIN-SLAM: half the surface sample range)."""
    max_correction_m: float = 0.03
    """A result farther than this from the constant-velocity prediction is a jump, not motion."""
    max_correction_rad: float = 0.35

    # -- loops and relocalisation ------------------------------------------------------------
    loop_submap_radius_m: float = 0.6
    """Loop verification registers against old neural points within this distance of the
    candidate keyframe's camera (the part of the old map the current view can see: the range)."""
    loop_min_valid_ratio: float = 0.3
    """Share of the scan that must find the old map (PIN-SLAM accepts 0.15 for loops; the old
    submap covers only what the candidate saw, so this is lower than for tracking)."""
    loop_max_residual_m: float = 0.0015
    """A loop's verification registration is accepted up to this robust RMS SDF (0.25 v)."""
    relocalise_kernel_scale: float = 4.0
    """After ``lost`` the first tries use a wider residual kernel (this times ``kernel_m``)."""
    relocalise_residual_ratio: float = 1.5
    """A relocalisation is trusted only when its robust RMS SDF is at most this times the median
    of the last tracked frames' (``max_residual_m`` alone is a ceiling for any view). After a
    blackout with motion (the bench's Monstera climb: 26 frames with no or too few points in
    range, 2 cm of climbing) the search near the last pose found wrong poses at 1.2-1.4 mm against 0.75 mm
    while tracking, and tracking went on from them (ATE 3-18 mm)."""

    # -- mesh --------------------------------------------------------------------------------
    mesh_resolution_m: float = 0.003
    """Marching-cubes grid step (half a voxel)."""
    mesh_min_neighbours: int = 5
    """Grid nodes with fewer neural points among their k nearest are not meshed."""

    device: str = "auto"
    """'auto' picks CUDA when ``torch.cuda.is_available()``, else CPU; or 'cpu', 'cuda', 'cuda:1'."""
    cpu_threads: int = 1
    """torch intra-op threads on the CPU (0: leave torch's default). One is fastest for these
    small tensors (see ``device.py``)."""
    seed: int = 0

    def check(self) -> None:
        positive = ("voxel_m", "input_voxel_m", "surface_range_m", "behind_m", "sigma_m",
                    "source_voxel_m", "kernel_m", "kernel_grad", "point_sigma_m",
                    "prior_sigma_translation_m", "prior_sigma_rotation_rad", "local_radius_m",
                    "local_travel_m", "max_residual_m", "mesh_resolution_m", "learning_rate")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"pin.{name} must be positive, got {getattr(self, name)}")
        if self.feature_dim < 1 or self.hidden_dim < 1 or not 1 <= self.knn <= 27:
            raise ConfigError("pin needs feature_dim >= 1, hidden_dim >= 1 and 1 <= knn <= 27")
        if not 1 <= self.min_neighbours <= self.knn:
            raise ConfigError("pin.min_neighbours must be within 1..knn")
        if self.map_every_frames < 1:
            raise ConfigError(f"pin.map_every_frames must be >= 1, got {self.map_every_frames}")
        if self.surface_samples < 1 or self.iterations < 0 or self.batch_size < 16:
            raise ConfigError("pin needs surface_samples >= 1, iterations >= 0, batch_size >= 16")
        if min(self.free_samples, self.behind_samples) < 0:
            raise ConfigError("pin.free_samples and behind_samples must be >= 0")
        if not 0 < self.free_begin_ratio < 1 or not 0 <= self.new_sample_fraction <= 1:
            raise ConfigError("pin.free_begin_ratio must be in (0, 1), new_sample_fraction in [0, 1]")
        for name in ("range_weight_ref_m", "range_weight_power", "loss_range_ref_m", "loss_range_power",
                     "map_max_range_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"pin.{name} must be >= 0 (0: off), got {getattr(self, name)}")
        if not self.relocalise_residual_ratio >= 1:
            raise ConfigError(f"pin.relocalise_residual_ratio must be >= 1, got {self.relocalise_residual_ratio}")
        if self.max_iterations < 1 or not 0 < self.min_grad_norm < 1 < self.max_grad_norm:
            raise ConfigError("pin needs max_iterations >= 1 and min_grad_norm < 1 < max_grad_norm")


# Ratios of each length to the voxel, from the first D405 tuning at v = 4 mm (PIN-SLAM's ratios,
# kernel 0.375 v), used by ``scaled`` and the room preset. The d405 preset now departs from them
# (v = 6 mm, kernel 0.5 v, input and source voxels fixed by the pixels): see ``PinConfig``.
_LENGTH_RATIOS = {
    "input_voxel_m": 0.4, "surface_range_m": 0.6, "behind_m": 2.0, "sigma_m": 0.2,
    "source_voxel_m": 1.25, "kernel_m": 0.375, "point_sigma_m": 0.25, "max_residual_m": 0.3,
    "mesh_resolution_m": 0.5, "prior_sigma_translation_m": 2.5,
}


def scaled(voxel_m: float, **overrides: Any) -> PinConfig:
    """A config whose lengths keep the ratios to ``voxel_m`` (ranges, windows: give them)."""
    values = {name: ratio * voxel_m for name, ratio in _LENGTH_RATIOS.items()}
    values["voxel_m"] = voxel_m
    values["converge_translation_m"] = 0.005 * voxel_m
    values.update(overrides)
    return PinConfig(**values)


def d405_pin_config() -> PinConfig:
    """The robot's settings (the dataclass defaults): D405 at 7-50 cm."""
    return PinConfig()


def room_pin_config() -> PinConfig:
    """Room scale (1-3 m): the ratios at v = 4 cm, windows and jump limits for a hand-held camera."""
    return scaled(0.04, local_radius_m=5.0, local_travel_m=3.0, loop_submap_radius_m=5.0,
                  max_correction_m=0.3, max_correction_rad=0.5, loop_max_residual_m=0.01,
                  prior_sigma_translation_m=0.1, prior_sigma_rotation_rad=0.1,
                  # The range weights and the earlier decoder freeze were measured on the
                  # D405 climbs only; room data keeps the settings its test was tuned with.
                  range_weight_ref_m=0.0, loss_range_ref_m=0.0, freeze_decoder_after=10,
                  map_every_frames=1)


PIN_PRESETS = {"d405": d405_pin_config, "room": room_pin_config}
