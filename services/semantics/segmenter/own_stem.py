"""The robot's own stem: where the camera mount says it must be, followed up the image.

The robot climbs a stem and its D405 is fixed to the body (``common.robot_geometry``): the
contact line (body x = 0, y = 0, along the stem) projects to a known line that enters the image
at its bottom edge, with a known depth at every row. So the stem the robot stands on needs no
colour to be found: it is the plant surface on that line, and it is followed upwards row by row
as one tube (a run of plant pixels whose depth changes smoothly and whose width matches one
radius at that depth). Colour only says "plant" here, so a green stem counts as much as bark.

Why row by row, and not a rigid cylinder: the body pitches on its ToF hold and stems bend, so a
straight cylinder from the mount fits the first ~5 cm only (measured on the simulator: residuals
grow to 1-3 cm by 15 cm up). The first rows are checked against the mount (``seed``); above them
the tube's own continuity carries it. A stake or a trellis post beside the stem never lies on
the contact line, and where it crosses in front of the stem the depth jumps, which ends the tube.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from common.robot_geometry import default_T_body_camera
from services.semantics.segmenter.base import CameraIntrinsics
from services.semantics.segmenter.config import OwnStemConfig


@dataclass(frozen=True)
class OwnStem:
    """The own stem found in one image: its pixels and its radius (NaN when not found)."""

    mask: np.ndarray
    radius_m: float
    rows: int

    @property
    def found(self) -> bool:
        return self.rows > 0


def contact_line(intrinsics: CameraIntrinsics, config: OwnStemConfig,
                 heights_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image column, row and depth of the contact line at body heights ``heights_m``."""
    T = default_T_body_camera(config.mount_tilt_rad, config.mount_offset_m)
    p_body = np.stack([np.zeros_like(heights_m), np.zeros_like(heights_m), heights_m], 1)
    p_cam = (p_body - T[:3, 3]) @ T[:3, :3]          # R^T (p - t)
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p_cam[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p_cam[:, 1] / z + intrinsics.cy
    return u, v, z


def _runs(row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (inclusive) columns of the True runs of a boolean row."""
    d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def _pick_run(row: np.ndarray, centre: float, reach: float) -> Optional[tuple[int, int]]:
    """The run containing ``centre``, else the nearest one within ``reach`` pixels."""
    starts, ends = _runs(row)
    if starts.size == 0:
        return None
    gap = np.maximum(0.0, np.maximum(starts - centre, centre - ends))
    k = int(np.argmin(gap))
    return (int(starts[k]), int(ends[k])) if gap[k] <= reach else None


def row_jumps(z: np.ndarray, measured: np.ndarray, ratio: float, max_gap_px: int = 5) -> np.ndarray:
    """Pixels between two horizontally consecutive measured depths (at most ``max_gap_px``
    apart) that differ by more than ``ratio`` x the nearer one: the silhouettes between
    surfaces, across the dropped and flying pixels a stereo camera leaves there. A dropout
    inside one surface is no jump, so it does not cut a stem into pieces."""
    h, w = z.shape
    cols = np.arange(w)[None, :]
    last = np.maximum.accumulate(np.where(measured, cols, -1), axis=1)         # last measured <= j
    nxt = np.minimum.accumulate(np.where(measured, cols, w)[:, ::-1], axis=1)[:, ::-1]  # first >= j
    left, right = last[:, :-1], nxt[:, 1:]                                     # straddling j | j+1
    ok = (left >= 0) & (right < w) & (right - left <= max_gap_px)
    rr = np.arange(h)[:, None]
    zl = z[rr, np.clip(left, 0, w - 1)]
    zr = z[rr, np.clip(right, 0, w - 1)]
    jump = ok & (np.abs(zl - zr) > ratio * np.minimum(zl, zr))
    out = np.zeros((h, w), bool)
    out[:, :-1] |= jump
    out[:, 1:] |= jump                  # a gap's pixels all straddle the same pair: all cut
    return out


@dataclass
class _Tube:
    """The state carried from row to row: centre and half-width [px], depth [m], radius samples."""

    centre: float
    half: float
    depth: Optional[float]
    radii: list
    #: (row, 1/depth) of the rows taken with depth, for the depth the tube has further up
    inverse_depths: list = field(default_factory=list)
    #: the row at which ``depth`` was measured
    depth_row: Optional[int] = None

    def radius(self) -> Optional[float]:
        return float(np.median(self.radii[-15:])) if self.radii else None

    def expected_depth(self, v: int, fit_rows: int = 24, min_samples: int = 6) -> tuple[Optional[float], int]:
        """The depth the tube should have at row ``v``, and how many rows that is extrapolated.

        A straight piece of stem is a 3-D line, and along the image of a 3-D line the inverse
        depth is an affine function of the row: so 1/z is fitted on the recent rows and carried
        on. The camera looks up along its own stem, so the depth grows by several per cent a row
        far up the image, faster than a fixed per-row tolerance allows."""
        if self.depth is None:
            return None, 0
        since = abs(v - self.depth_row) if self.depth_row is not None else 0
        recent = self.inverse_depths[-fit_rows:]
        n = len(recent)
        if n >= min_samples and abs(recent[-1][0] - recent[0][0]) >= min_samples:
            # least squares of q = a + b r over at most fit_rows samples (plain sums: this runs
            # once a row, and numpy's per-call cost would be most of it)
            mr = sum(r for r, _ in recent) / n
            mq = sum(q for _, q in recent) / n
            srr = sum((r - mr) ** 2 for r, _ in recent)
            if srr > 0:
                b = sum((r - mr) * (q - mq) for r, q in recent) / srr
                q = mq + b * (v - mr)
                if q > 0:
                    return 1.0 / q, 0
        return self.depth, since


def _seed(rows: np.ndarray, z: np.ndarray, valid: np.ndarray, f: float, column: float, v0: int,
          config: OwnStemConfig, line_depth: Optional[np.ndarray] = None) -> Optional[tuple[int, _Tube]]:
    """Where the tube starts: the lowest of the bottom ``seed_rows`` rows where a plant run covers
    the contact line's column at a near depth, and the stem's radius.

    A leaf touching the stem in the image widens a row's run on one side, never narrows it, so
    the radius is a low quantile of the rows' radii; a row too wide for it is cut back to the
    contact line's column +- that radius."""
    w = rows.shape[1]
    found = []                                   # (row, a, b, depth or None)
    radii = []
    for v in range(v0, max(-1, v0 - config.seed_rows), -1):
        run = _pick_run(rows[v], column, config.seed_follow_px)
        if run is None:
            continue
        a, b = run
        hw = 0.5 * (b - a + 1)
        m = max(1, int(hw / 3.0))
        c = (a + b) // 2
        zs = z[v, c - m:c + m + 1][valid[v, c - m:c + m + 1]]
        zr = float(np.median(zs)) if zs.size >= 3 else None
        if zr is not None and zr > config.seed_max_depth_m:
            continue
        found.append((v, a, b, zr))
        if zr is not None and a > 0 and b < w - 1:
            radii.append(hw * zr / f)
    if not found:
        return None
    if not radii and line_depth is not None and config.seed_depth_from_mount:
        # no depth in the seed rows (the stem nearer than the camera measures): the mount says
        # how far the contact line is at each row, which gives the radius from the width
        radii = [0.5 * (b - a + 1) * float(line_depth[v]) / f for v, a, b, _ in found
                 if a > 0 and b < w - 1 and np.isfinite(line_depth[v])]
    r = float(np.quantile(radii, 0.25)) if radii else None
    if r is not None and r < config.min_radius_m:
        return None
    if r is not None and r > config.max_radius_m:
        return None                                  # a pole or a post, too thick to climb
    # start at the lowest row with depth (nearer than 7 cm a D405 measures nothing): a row
    # without depth says nothing of its width, so a wall run merged into it would pass
    v, a, b, zr = next((row for row in found if row[3] is not None), found[0])
    half = 0.5 * (b - a + 1)
    centre = 0.5 * (a + b)
    if r is not None and zr is not None:
        expect = f * r / zr
        if half > expect * (1.0 + config.max_width_growth) + 1.5:
            centre, half = column, expect
    return v, _Tube(centre, half, zr, [r] if r is not None else [], depth_row=v if zr is not None else None)


def find_own_stem(plant: np.ndarray, z: np.ndarray, valid: np.ndarray, intrinsics: CameraIntrinsics,
                  config: OwnStemConfig, bark: Optional[np.ndarray] = None) -> OwnStem:
    """Follow the robot's own stem up the image from where the mount puts it.

    ``plant`` is where colour says plant, ``z`` depth in metres and ``valid`` where it can be
    used (occlusion-edge pixels, where flying pixels sit, left out). Returns the tube's pixels
    (plant pixels with or without depth) and the median radius of its rows seen whole.
    ``bark`` (where colour says bark rather than green), when given, keeps the tube in the colour
    class of its seed: bark and green still separate, a green stem simply is not vetoed."""
    h, w = plant.shape
    mask = np.zeros((h, w), bool)
    none = OwnStem(mask, float("nan"), 0)
    if not config.enabled:
        return none
    lu, lv, lz = contact_line(intrinsics, config, np.linspace(0.05, 1.0, 400))
    inside = (lz > 0) & (lu >= 0) & (lu < w) & (lv >= 0) & (lv < h)
    if not inside.any():
        return none
    # the mount puts the contact line in the plane through the camera centre that holds the
    # stem's axis: whatever the body's pitch, it is the same image line (for this mount a column)
    k = int(np.argmax(lv[inside]))
    column, v0 = float(lu[inside][k]), int(np.floor(lv[inside][k]))
    # the contact line's depth at each image row (NaN where it is not in the image)
    order = np.argsort(lv[inside])
    rows_v = np.arange(h, dtype=np.float64)
    line_depth = np.interp(rows_v, lv[inside][order], lz[inside][order], left=np.nan, right=np.nan)
    # runs: plant pixels, 1-2 px gaps (a highlight, a dropout) closed, cut at depth jumps
    closed = cv2.morphologyEx(plant.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((1, 5), np.uint8)) > 0
    measured = np.isfinite(z) & (z > 0)
    rows_all = closed & ~row_jumps(z, measured, config.max_row_depth_step)
    rows_all = restrict_dropouts(rows_all, measured, config.max_dropout_px, config.max_unmeasured)
    rows_all = bridge_occluders(rows_all, z, measured, config.max_row_depth_step, config.max_bridge_px)
    f = float(intrinsics.fx)
    # a bent stem or a vine winding round its string leaves the contact line's column within
    # the first centimetres: every plant run near it in the bottom rows is a candidate seed,
    # nearest first, and the first that makes a tube (a climbable radius, followed far enough
    # up the image) is the own stem. A support is set beside the stem, so it comes later.
    for centre in seed_columns(rows_all, column, v0, config, z, f):
        rows, closed_c = rows_all, closed
        if bark is not None:
            # the colour class of the seed's column in the seed rows (a stake of another
            # colour touching the stem in the image then stays out of the tube)
            col = int(np.clip(round(centre), 0, w - 1))
            lo = max(0, v0 - config.seed_rows + 1)
            on = plant[lo:v0 + 1, col]
            if on.any():
                seed_bark = bool(np.mean(bark[lo:v0 + 1, col][on]) > 0.5)
                rows = rows_all & (bark == seed_bark)
                closed_c = closed & (bark == seed_bark)
        found = _track(rows, closed_c, z, valid, f, centre, v0, config, line_depth)
        if found.found:
            return found
    return none


def bridge_occluders(rows: np.ndarray, z: np.ndarray, measured: np.ndarray, ratio: float,
                     max_px: int) -> np.ndarray:
    """``rows`` with the gaps of at most ``max_px`` pixels closed where nothing in the gap lies
    behind the two runs beside it, and those agree in depth (within ``ratio``): a string, a
    tendril or a petiole in front of the stem splits its row in the image, not in the depth.
    A gap showing something further away (the background between a stem and a stake) stays."""
    h, w = rows.shape
    cols = np.arange(w)[None, :]
    rr = np.arange(h)[:, None]
    last = np.maximum.accumulate(np.where(rows, cols, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(rows, cols, w)[:, ::-1], axis=1)[:, ::-1]
    gap = ~rows & (last >= 0) & (nxt < w) & (nxt - last - 1 <= max_px)
    if not gap.any():
        return rows
    zl = z[rr, np.clip(last, 0, w - 1)]
    zr = z[rr, np.clip(nxt, 0, w - 1)]
    both = measured[rr, np.clip(last, 0, w - 1)] & measured[rr, np.clip(nxt, 0, w - 1)]
    near = np.minimum(zl, zr)
    same = both & (np.abs(zl - zr) <= ratio * near)
    behind = gap & measured & (z > near * (1.0 + ratio))
    cb = np.cumsum(behind, axis=1)
    nbad = cb[rr, np.clip(nxt, 0, w - 1)] - cb[rr, np.clip(last, 0, w - 1)]
    return rows | (gap & same & (nbad == 0))


def restrict_dropouts(rows: np.ndarray, measured: np.ndarray, max_dropout_px: int,
                      max_unmeasured: float = 1.0) -> np.ndarray:
    """Depth before colour: in a row's run that is mostly without depth (more than
    ``max_unmeasured`` times as many pixels without depth as with), pixels without depth stay
    only as a dropout within ``max_dropout_px`` of a measured one (a stem's speckle, its
    silhouette), so a plant-coloured wall beyond the range cannot widen the tube's rows to the
    image edge. A run mostly measured keeps its unmeasured part (a stereo shadow band along a
    thick stem is narrower than the stem), and a run with no depth at all (the stem's first
    centimetres, nearer than the D405 measures) is kept whole: there colour is all there is."""
    k = 2 * int(max_dropout_px) + 1
    near = cv2.dilate(measured.astype(np.uint8), np.ones((1, k), np.uint8)) > 0
    h, w = rows.shape
    flat = rows.reshape(-1)
    starts = flat & ~np.concatenate([[False], flat[:-1]])
    starts.reshape(h, w)[:, 0] = flat.reshape(h, w)[:, 0]      # a run never spans two rows
    run_id = np.cumsum(starts) * flat
    n = int(run_id.max()) + 1
    with_depth = np.bincount(run_id, weights=(measured.reshape(-1) & flat), minlength=n)
    without = np.bincount(run_id, weights=(~measured.reshape(-1) & flat), minlength=n)
    whole = (with_depth == 0) | (without <= max_unmeasured * with_depth)
    keep = flat & (near.reshape(-1) | whole[run_id])
    return keep.reshape(h, w)


def seed_columns(rows: np.ndarray, column: float, v0: int, config: OwnStemConfig,
                 z: Optional[np.ndarray] = None, f: float = 1.0) -> list[float]:
    """Centres of the plant runs within ``seed_reach_px`` of the contact line's column in the
    bottom ``seed_rows`` rows (and, where the run has depth ``z``, within ``seed_reach_m`` at
    that depth for focal length ``f``), nearest to the column first (at most
    ``max_seed_candidates``)."""
    found: list[tuple[float, float]] = []
    for v in range(v0, max(-1, v0 - config.seed_rows), -4):
        starts, ends = _runs(rows[v])
        for a, b in zip(starts, ends):
            gap = max(0.0, a - column, column - b)
            if gap > config.seed_reach_px:
                continue
            if z is not None and gap > 0:
                zs = z[v, a:b + 1]
                zs = zs[np.isfinite(zs) & (zs > 0)]
                if zs.size and gap * float(np.median(zs)) / f > config.seed_reach_m:
                    continue
            c = float(np.clip(column, a, b))     # the column itself when the run covers it
            if all(abs(c - q) > 3.0 for _, q in found):
                found.append((gap, c))
    found.sort()
    return [c for _, c in found[:config.max_seed_candidates]]


def _track(rows: np.ndarray, closed: np.ndarray, z: np.ndarray, valid: np.ndarray, f: float, column: float,
           v0: int, config: OwnStemConfig, line_depth: Optional[np.ndarray] = None) -> OwnStem:
    """Seed the tube at ``column`` in the bottom rows and follow it up the image row by row."""
    h, w = rows.shape
    mask = np.zeros((h, w), bool)
    none = OwnStem(mask, float("nan"), 0)
    seeded = _seed(rows, z, valid, f, column, v0, config, line_depth)
    if seeded is None:
        return none
    v_start, tube = seeded
    n = 0
    gap, velocity, with_depth = 0, 0.0, 0
    for v in range(v_start, -1, -1):
        run = _pick_run(rows[v], tube.centre, max(2.0, 0.5 * tube.half) + gap)
        zr = None
        if run is not None:
            a, b = run
            # depth along the tube's middle (its silhouette edges are the noisiest)
            m = max(1.0, tube.half / 3.0)
            lo, hi = max(a, int(tube.centre - m)), min(b, int(tube.centre + m))
            zs = z[v, lo:hi + 1][valid[v, lo:hi + 1]] if hi >= lo else np.zeros(0)
            zr = float(np.median(zs)) if zs.size else None
        # going up its own stem the camera looks ever further: nearer is an occluder (a leaf in
        # front), much further is what lies behind; either way the tube coasts for a few rows
        step = config.max_row_depth_step
        z_ref, since = tube.expected_depth(v) if config.depth_trend else (tube.depth, 0)
        lost = run is None or (zr is not None and z_ref is not None
                               and not z_ref * (1.0 - step) <= zr <= z_ref * (1.0 + step * (1 + gap + since)))
        if lost:
            gap += 1
            if gap > config.max_gap_rows:
                break
            tube.centre += velocity
            continue
        coasted, prev_gap, gap = gap > 0, gap, 0
        # one radius at every depth: the half-width the tube must have at this row's depth
        r_est = tube.radius()
        with_depth += zr is not None
        if r_est is None and with_depth >= config.min_tube_rows:
            break                                     # no row seen whole with depth: not a tube
        expect = f * r_est / zr if (r_est is not None and zr is not None) else tube.half
        limit = expect * (1.0 + config.max_width_growth) + 1.5
        left_ok = a > 0 and a >= tube.centre - limit      # a true silhouette edge on that side
        right_ok = b < w - 1 and b <= tube.centre + limit
        if coasted and not (left_ok and right_ok and 0.5 * (b - a + 1) >= 0.6 * expect):
            gap = prev_gap + 1                        # after an occluder: only the whole tube again
            if gap > config.max_gap_rows:
                break
            tube.centre += velocity
            continue
        if left_ok and right_ok:
            centre, half = 0.5 * (a + b), 0.5 * (b - a + 1)
            if zr is not None:
                tube.radii.append(half * zr / f)
        elif left_ok:                                 # something joins on the right: keep the tube
            half = min(expect, 0.5 * (b - a + 1))
            centre = a + half
        elif right_ok:
            half = min(expect, 0.5 * (b - a + 1))
            centre = b - half
        else:
            centre, half = tube.centre, expect
        if half < config.min_half_width_px:
            break
        if zr is not None and half * zr / f > config.max_radius_m * 1.5 and a > 0 and b < w - 1:
            break
        a2, b2 = max(a, int(np.floor(centre - half))), min(b, int(np.ceil(centre + half)))
        mask[v, a2:b2 + 1] = True
        n += 1
        velocity = 0.7 * velocity + 0.3 * (centre - tube.centre)
        tube.centre, tube.half = centre, half
        if zr is not None:
            tube.depth, tube.depth_row = zr, v
            tube.inverse_depths.append((v, 1.0 / zr))
    r = tube.radius()
    if n < config.min_tube_rows or r is None:
        # too short to be sure it is the robot's own stem, or never seen whole with depth
        return OwnStem(np.zeros((h, w), bool), float("nan"), 0)
    return OwnStem(mask & closed, float("nan") if r is None else r, n)


def _axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centroid, unit principal direction and elongation (1 - l2/l1) of a 3-D point set."""
    c = points.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((points - c).T))
    return c, evecs[:, 2], 1.0 - float(evals[1] / max(evals[2], 1e-12))


def supports_beside(stem: np.ndarray, own: OwnStem, z: np.ndarray, intrinsics: CameraIntrinsics,
                    config: OwnStemConfig, bark: Optional[np.ndarray] = None) -> np.ndarray:
    """The parts of ``stem`` (a mask of stem-like pixels with depth) that are a support beside
    the own stem: not image-connected to it, elongated, parallel to it and offset from its axis.

    A stake, a trellis post or a string is set up beside the stem and along it; a branch or a
    side shoot leaves the stem at an angle; a piece of the same stem seen past an occluder lies on
    its axis. So "parallel but beside" marks a support, whatever its radius. With ``bark`` (the
    bark-not-green colour class) a support must also differ in colour class from the own stem: a
    bamboo stake beside a green stem; a parallel branch of the same bark is given the benefit of
    the doubt (the own stem may be a twig in a view that is not the robot's)."""
    out = np.zeros(stem.shape, bool)
    if own.rows < config.support_min_tube_rows:
        return out                                   # too short a tube to be sure it is the robot's stem
    own_bark = bool(np.mean(bark[own.mask]) > 0.5) if bark is not None and own.mask.any() else None
    if own_bark is not None:
        # only the other colour class can be a support; split by class first, so a stake that
        # touches the stem in the image (no depth jump between them) is a part of its own
        stem = stem & (bark != own_bark)
    n, lab = cv2.connectedComponents(stem.astype(np.uint8), connectivity=8)
    if n <= 1:
        return out
    touching = np.zeros(n, bool)
    touching[np.unique(lab[own.mask & stem])] = True
    v, u = np.nonzero(own.mask & (z > 0))
    if v.size < 20:
        return out

    def points(vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        zz = z[vv, uu].astype(np.float64)
        return np.stack([(uu - intrinsics.cx) * zz / intrinsics.fx, (vv - intrinsics.cy) * zz / intrinsics.fy, zz], 1)

    c0, d0, _ = _axis(points(v, u))
    r0 = own.radius_m if np.isfinite(own.radius_m) else config.max_radius_m
    cos_max = np.cos(np.radians(config.support_max_angle_deg))
    flat = lab.reshape(-1)
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(n + 1))
    for k in range(1, n):
        if touching[k]:
            continue
        idx = order[starts[k]:starts[k + 1]]
        if idx.size < 20:
            continue
        vv, uu = np.divmod(idx, stem.shape[1])
        if own_bark is not None and bool(np.mean(bark[vv, uu]) > 0.5) == own_bark:
            continue
        c, d, elong = _axis(points(vv, uu))
        if elong < config.support_min_elongation or abs(float(d @ d0)) < cos_max:
            continue                                  # a blob, or a branch leaving at an angle
        off = (c - c0) - float((c - c0) @ d0) * d0
        if np.linalg.norm(off) > 2.0 * r0 + config.support_min_gap_m:
            out[vv, uu] = True
    return out
