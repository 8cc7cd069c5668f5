"""Which SLAM preset suits a data set: one rule, used by ``stembot slam run`` and ``map build --slam``.

A preset's lengths (voxels, gates, kernel) are fitted to its working depth range
(``PreprocessConfig.min_range_m`` / ``max_range_m``: 7-50 cm for ``d405``, 0.3-4 m for ``room``),
so the data's depth range picks it, never the kind of source it came from: a ``tum:`` folder of a
D405 climb needs ``d405``, a room scan ``room``. The evidence, best first:

1. the depth range the folder declares (``intrinsics.json``'s ``depth_range_m``), the sensor's own
   statement;
2. else the depths of the first frames (a sample of valid pixels, metres).

Each preset scores the share of that evidence inside its range, in log depth for a declared
range (depth error and voxel sizes scale with depth, so a decade counts the same near and far)
and by count for a sample. The best share wins; on a tie (within ``TIE``) the narrower preset
wins, because its finer voxels resolve what the coarser one averages away. An explicit preset
(``--preset``) is taken as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from common.errors import ConfigError
from services.slam.config import PRESETS, preset_config

TIE = 0.01
"""Shares closer than this are a tie (broken by the narrower preset)."""
SAMPLE_FRAMES = 5
"""Frames whose depths make the sample when a folder declares no range."""
SAMPLE_POINTS = 20000
"""Valid depths kept from those frames (a fixed-stride subset): a histogram, not an image."""


@dataclass(frozen=True)
class PresetChoice:
    """The preset taken and why, as values (``why`` is the sentence the commands print)."""

    name: str
    basis: str
    """``explicit`` (asked for), ``depth_range`` (declared by the data), ``depth_sample`` (measured
    on the first frames) or ``default`` (no evidence: the robot's own camera)."""
    shares: tuple[tuple[str, float], ...] = ()
    """Per preset, the share of the evidence inside its range (empty for explicit / default)."""
    why: str = ""

    def message(self) -> str:
        """One line for the commands: ``SLAM preset d405: ...``."""
        return f"SLAM preset {self.name}: {self.why}"


def preset_range(name: str) -> tuple[float, float]:
    """The working depth range of a preset (its preprocessing limits), metres."""
    p = preset_config(name).preprocess
    return float(p.min_range_m), float(p.max_range_m)


def _log_overlap(lo: float, hi: float, a: float, b: float) -> float:
    """Share of ``[lo, hi]`` (log depth) inside ``[a, b]``; a point range counts as 1 or 0."""
    lo_c, hi_c = max(lo, a), min(hi, b)
    if hi <= lo:
        return 1.0 if a <= lo <= b else 0.0
    if hi_c <= lo_c:
        return 0.0
    return (math.log(hi_c) - math.log(max(lo_c, 1e-6))) / (math.log(hi) - math.log(max(lo, 1e-6)))


def _pick(shares: dict[str, float]) -> str:
    best = max(shares.values())
    tied = [n for n, s in shares.items() if s >= best - TIE]
    return min(tied, key=lambda n: math.log(preset_range(n)[1] / max(preset_range(n)[0], 1e-6)))


def _fmt(shares: dict[str, float]) -> str:
    return ", ".join(f"{n} {lo:g}-{hi:g} m holds {100 * s:.0f} %"
                     for n, s in shares.items() for lo, hi in [preset_range(n)])


def choose_preset(depth_range_m: tuple[float, float] | None = None,
                  depth_sample_m: np.ndarray | None = None, explicit: str | None = None) -> PresetChoice:
    """The preset for data with this declared depth range, else this sample of depths (metres;
    zeros and non-finite values are no measurement). ``explicit`` wins. Raises ``ConfigError`` on
    an unknown explicit name or a declared range that is not ``0 <= min < max``, finite."""
    if explicit is not None:
        preset_config(explicit)  # unknown names: one clear error
        return PresetChoice(explicit, "explicit", why="asked for (--preset)")
    if depth_range_m is not None:
        try:
            lo, hi = (float(v) for v in depth_range_m)
        except (TypeError, ValueError):
            raise ConfigError(f"depth range {depth_range_m!r} must be two numbers (min, max) in metres") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ConfigError(f"depth range {lo:g}-{hi:g} m must be finite with 0 <= min < max")
        shares = {n: _log_overlap(lo, hi, *preset_range(n)) for n in PRESETS}
        name = _pick(shares)
        return PresetChoice(name, "depth_range", tuple(shares.items()),
                            f"the data's declared depth range {lo:g}-{hi:g} m (intrinsics.json): {_fmt(shares)}")
    z = np.asarray(depth_sample_m if depth_sample_m is not None else [], np.float64).ravel()
    z = z[np.isfinite(z) & (z > 0)]
    if z.size == 0:
        default = next(iter(PRESETS))
        return PresetChoice(default, "default",
                            why="no declared depth range and no valid depth to measure: the robot's camera")
    shares = {n: float(np.count_nonzero((z >= a) & (z <= b))) / z.size
              for n in PRESETS for a, b in [preset_range(n)]}
    name = _pick(shares)
    q5, q50, q95 = np.percentile(z, [5, 50, 95])
    return PresetChoice(name, "depth_sample", tuple(shares.items()),
                        f"depths of the first frames ({z.size} valid, 5/50/95 % at {q5:.2f}/{q50:.2f}/{q95:.2f} m, "
                        f"no declared range): {_fmt(shares)}")


def depth_sample(frames: Iterable, max_points: int = SAMPLE_POINTS) -> np.ndarray:
    """Valid depths (metres) of ``frames`` (``DepthFrameLike``: ``depth`` and ``depth_scale``), at
    most ``max_points`` by a fixed stride, so the sample is reproducible."""
    parts = []
    for f in frames:
        d = np.asarray(f.depth)
        z = d[d > 0].astype(np.float64) / float(f.depth_scale)
        parts.append(z)
    z = np.concatenate(parts) if parts else np.zeros(0)
    if z.size > max_points:
        z = z[:: int(math.ceil(z.size / max_points))]
    return z


def choose_for_frames(frames: Iterable, depth_range_m: tuple[float, float] | None = None,
                      explicit: str | None = None, n_frames: int = SAMPLE_FRAMES) -> PresetChoice:
    """``choose_preset`` for a source: its declared range, else the first ``n_frames`` frames' depths
    (read only when needed)."""
    if explicit is not None or depth_range_m is not None:
        return choose_preset(depth_range_m, None, explicit)
    first = []
    for f in frames:
        first.append(f)
        if len(first) >= n_frames:
            break
    return choose_preset(None, depth_sample(first))
