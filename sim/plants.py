"""Procedural, seeded plants: the paper's four specimens and its traversal bench.

``make_plant(name, seed)`` builds a ``Plant`` from a preset; the same name and seed always give
the same geometry. Presets follow the paper's Fig. mapping-experiments: Dracaena (single trunk,
crown of long strap leaves), Olea (forked trunk, many small leaves), Monstera (leaning stems, a
moss pole, large fenestrated leaves on long petioles, stem and leaf of similar green) and Ficus
lyrata (one trunk, broad fiddle leaves). The bench reproduces the 3D-printed PLA tests: straight
stems of 7/16/20/33 mm, a 90-degree junction on 16 mm and a 50 mm-radius curve on 20 mm.

Keyword overrides go to the preset (``stake=True``, ``protrusions=[...]``, ``leaf_scale=0.5``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import PlantError
from .frames import any_perpendicular, axis_angle, normalize
from .meshing import MeshPart, frustum, disk, leaf, merge, sphere, tube, box
from .plant import LABEL_LEAF, LABEL_OTHER, LABEL_STEM, Plant
from .skeleton import Protrusion, Segment, Skeleton

Z = np.array([0.0, 0.0, 1.0])
GOLDEN_ANGLE = np.pi * (3 - np.sqrt(5))  # phyllotaxis: successive leaves this far apart about the stem


class _Builder:
    """Collects segments, organs and parts while a preset grows a plant."""

    def __init__(self, name: str, seed: int, stem_material: str):
        self.name, self.seed = name, seed
        self.rng = np.random.default_rng(seed)
        self.stem_material = stem_material
        self.segments: list[Segment] = []
        self.parts: dict[tuple[str, int], list[MeshPart]] = {}
        self.protrusions: list[Protrusion] = []
        self.leaves = 0
        self.base_z = 0.0

    def add(self, part: MeshPart) -> None:
        self.parts.setdefault((part.material, part.label), []).append(part)

    def stem(self, points, radii, parent: int = -1, parent_s: float = 0.0) -> int:
        sid = len(self.segments)
        self.segments.append(Segment(sid, parent, points, radii, parent_s))
        return sid

    def leaf(self, origin, direction, up, length, width, shape, material, **kw) -> None:
        tint = float(self.rng.uniform(-1, 1))
        self.add(leaf(origin, direction, up, length, width, shape, material, LABEL_LEAF, tint,
                      rng=self.rng, **kw))
        self.leaves += 1

    def petiole(self, base, direction, length, radius, material, droop=0.6, n=10):
        """A thin curved stalk (obstacle label); returns its tip point and tip direction."""
        pts = grow(base, direction, length, n, self.rng, wobble=0.0, gravitropism=-droop)
        seg = Segment(-1, -1, pts, np.linspace(radius, radius * 0.7, len(pts)))
        self.add(tube(seg, material, LABEL_LEAF, tint=float(self.rng.uniform(-1, 1)), ds=0.008,
                      min_ring=6, max_ring=8))
        return pts[-1], normalize(pts[-1] - pts[-2])

    def trunk(self, lean: float, length: float, n: int, r0: float, r1: float, r_min: float = 0.0,
              **growth) -> int:
        """The main stem from the soil, ``lean`` rad off vertical at a random azimuth, tapering
        linearly from radius ``r0`` to ``r1`` but never below ``r_min``; ``growth`` goes to ``grow``."""
        d0 = _dir(Z, lean, self.rng.uniform(0, 6.28))
        pts = grow([0, 0, -0.02], d0, length, n, self.rng, **growth)
        return self.stem(pts, np.maximum(_tapered(len(pts), r0, r1), r_min))

    def pot(self, height, r_top, r_bottom, material, soil_depth=0.015):
        self.base_z = -height
        self.add(frustum(-height, 0.0, r_bottom, r_top, material, LABEL_OTHER, closed_bottom=True))
        # Rim: a short outward lip so the pot reads as a pot from above.
        self.add(frustum(-0.012, 0.0, r_top + 0.006, r_top + 0.006, material, LABEL_OTHER, closed_bottom=False))
        self.add(disk(-soil_depth, r_top - 0.002, "soil", LABEL_OTHER, n=48))

    def build(self, bump_segments: bool = True, meta: dict | None = None,
              protrusions: list[Protrusion] | None = None) -> Plant:
        """The plant; ``protrusions`` (a caller's, e.g. a test's bumps) join the preset's own."""
        self.protrusions += list(protrusions or [])
        skel = Skeleton(self.segments)
        by_seg: dict[int, list[Protrusion]] = {}
        for b in self.protrusions:
            by_seg.setdefault(b.segment, []).append(b)
        for seg in skel.segments:
            tint = float(self.rng.uniform(-0.5, 0.5))
            self.add(tube(seg, self.stem_material, LABEL_STEM, tint, bumps=by_seg.get(seg.id, ())))
            self.add(sphere(seg.points[-1], seg.radii[-1], self.stem_material, LABEL_STEM, tint, 6, 12))
        for j in skel.junctions():
            r = skel[j.parent].frame_at(j.s)[4]
            self.add(sphere(j.point, r, self.stem_material, LABEL_STEM, 0.0, 8, 14))
        parts = [merge(v) for v in self.parts.values()]
        return Plant(self.name, self.seed, skel, parts, list(self.protrusions), self.leaves,
                     self.base_z, meta or {})


def grow(p0, d0, length: float, n: int, rng: np.random.Generator, wobble: float = 0.05,
         gravitropism: float = 0.0, bend: float = 0.0, bend_axis=None) -> np.ndarray:
    """A smooth centre line: ``n`` points over ``length`` from ``p0`` heading ``d0``.

    ``wobble`` is the random turning (rad per metre, smoothed), ``gravitropism`` turns the
    heading towards +z (negative: droops), ``bend`` is a steady turn (rad per metre) about
    ``bend_axis``.
    """
    d = normalize(np.asarray(d0, float))
    p = np.asarray(p0, float)
    step = length / (n - 1)
    pts = [p.copy()]
    turn = np.zeros(3)
    for _ in range(n - 1):
        turn = 0.7 * turn + 0.3 * rng.normal(0, 1, 3) * wobble
        d = d + (turn - np.dot(turn, d) * d) * step
        if gravitropism:
            g = Z - np.dot(Z, d) * d
            d = d + gravitropism * g * step
        if bend and bend_axis is not None:
            d = axis_angle(bend_axis, bend * step) @ d
        d = normalize(d)
        p = p + d * step
        pts.append(p.copy())
    return np.array(pts)


def _dir(t: np.ndarray, angle: float, azimuth: float) -> np.ndarray:
    """Direction at ``angle`` from tangent ``t``, at ``azimuth`` around it."""
    n = any_perpendicular(t)
    b = np.cross(t, n)
    e = np.cos(azimuth) * n + np.sin(azimuth) * b
    return normalize(np.cos(angle) * t + np.sin(angle) * e)


def _surface(seg: Segment, s: float, azimuth_dir: np.ndarray):
    p, t, _, _, r = seg.frame_at(s)
    e = normalize(azimuth_dir - np.dot(azimuth_dir, t) * t)
    return p + r * e, t, e


def _surface_at(seg: Segment, s: float, az: float):
    """``_surface`` towards world azimuth ``az`` (rad about +z): where a leaf or bud sits."""
    return _surface(seg, s, np.array([np.cos(az), np.sin(az), 0.0]))


def _leaf_up(direction: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    up = Z - np.dot(Z, direction) * direction
    return normalize(up) if np.linalg.norm(up) > 0.05 else normalize(fallback)


def _tapered(n: int, r0: float, r1: float) -> np.ndarray:
    return np.linspace(r0, r1, n)


# ----------------------------------------------------------------------------------- presets

def dracaena(seed: int = 0, stake: bool = False, leaf_scale: float = 1.0,
             protrusions: list[Protrusion] | None = None) -> Plant:
    b = _Builder("dracaena", seed, "bark_dracaena")
    rng = b.rng
    b.pot(0.20, 0.115, 0.085, "pot_black")
    t0 = b.trunk(0.04, 0.50, 60, 0.0135, 0.011, wobble=0.25, gravitropism=0.5)
    seg = b.segments[t0]
    # Leaf scars: low rings of bumps, well under the torque limit.
    for s in np.arange(0.06, 0.42, 0.05):
        b.protrusions.append(Protrusion(t0, float(s), float(rng.uniform(0, 6.28)), 0.0008, 0.003))
    n_leaves = int(48 * leaf_scale)
    for k in range(n_leaves):
        frac = k / max(1, n_leaves - 1)
        s = seg.length * (0.80 + 0.2 * frac)
        az = k * GOLDEN_ANGLE
        p, t, e = _surface_at(seg, s, az)
        elev = np.radians(rng.uniform(10, 35) + 55 * frac)  # lower leaves spread, upper rise
        d = normalize(np.cos(elev) * e + np.sin(elev) * t)
        L = rng.uniform(0.22, 0.33) * (1.05 - 0.3 * frac)
        b.leaf(p, d, _leaf_up(d, t), L, rng.uniform(0.032, 0.045), "strap", "leaf_dracaena",
               droop=float(rng.uniform(0.9, 1.6) * (1.1 - 0.6 * frac)), fold=0.25, n_len=12, n_wid=2)
    if stake:
        _stake(b, 0.02, 0.5)
    return b.build(meta={"d_tof_m": 0.021, "paper_height_m": 0.889, "goal": (-0.1, 0.3, 1.5)},
                   protrusions=protrusions)


def olea(seed: int = 0, stake: bool = False, leaf_scale: float = 1.0,
         protrusions: list[Protrusion] | None = None) -> Plant:
    b = _Builder("olea", seed, "bark_olea")
    rng = b.rng
    b.pot(0.18, 0.10, 0.075, "pot_black")
    t0 = b.trunk(0.03, 0.32, 40, 0.0115, 0.0105, wobble=0.3, gravitropism=0.3)
    ts = b.segments[t0]
    tip_t = ts.T[-1]
    az = rng.uniform(0, 2 * np.pi)
    branches = []
    for k, (ang, r0, L) in enumerate([(rng.uniform(16, 24), 0.0088, rng.uniform(0.66, 0.72)),
                                      (rng.uniform(18, 28), 0.0078, rng.uniform(0.56, 0.64))]):
        d = _dir(tip_t, np.radians(ang), az + k * np.pi + rng.normal(0, 0.2))
        pts = grow(ts.points[-1], d, L, 70, rng, wobble=0.35, gravitropism=0.35)
        branches.append(b.stem(pts, _tapered(len(pts), r0, r0 * 0.55), t0, ts.length))
    twigs = []
    for bid in branches:
        bs = b.segments[bid]
        for k in range(5):
            s = bs.length * rng.uniform(0.25 + 0.14 * k, 0.32 + 0.14 * k)
            _, t, _, _, r = bs.frame_at(s)
            d = _dir(t, np.radians(rng.uniform(30, 65)), rng.uniform(0, 2 * np.pi))
            pts = grow(bs.frame_at(s)[0], d, rng.uniform(0.14, 0.26), 20, rng, wobble=0.6,
                       gravitropism=0.8)
            rr = max(0.004, min(r * 0.8, 0.0048))
            twigs.append(b.stem(pts, _tapered(len(pts), rr, 0.0035), bid, s))
    # Knots: most below the torque limit, one that is not (the paper's Olea protrusions).
    for bid in [t0] + branches:
        bs = b.segments[bid]
        for _ in range(2):
            b.protrusions.append(Protrusion(bid, float(rng.uniform(0.08, 0.9) * bs.length),
                                            float(rng.uniform(0, 6.28)), float(rng.uniform(0.0008, 0.002)), 0.004))
    b.protrusions.append(Protrusion(branches[1], float(0.5 * b.segments[branches[1]].length),
                                    float(rng.uniform(0, 6.28)), 0.0045, 0.005))
    # Small lanceolate leaves in opposite pairs along twigs and the upper branches.
    spacing = 0.016 / max(leaf_scale, 1e-3)
    for sid in branches + twigs:
        sg = b.segments[sid]
        start = sg.length * (0.3 if sid in branches else 0.1)
        for i, s in enumerate(np.arange(start, sg.length - 0.005, spacing)):
            _, t, n, bb, _ = sg.frame_at(s)
            for side in (0, np.pi):
                az2 = i * np.pi / 2 + side + rng.normal(0, 0.3)
                p, t, e = _surface(sg, s, np.cos(az2) * n + np.sin(az2) * bb)
                d = normalize(np.cos(np.radians(rng.uniform(35, 60))) * t + np.sin(np.radians(45)) * e)
                b.leaf(p, d, _leaf_up(d, e), rng.uniform(0.04, 0.065), rng.uniform(0.008, 0.013),
                       "lanceolate", "leaf_olive", droop=float(rng.uniform(0.1, 0.5)), fold=0.1,
                       n_len=5, n_wid=1)
    if stake:
        _stake(b, 0.025, 0.6)
    return b.build(meta={"d_tof_m": 0.020, "paper_height_m": 1.219, "goal": (0.0, 1.0, 3.0)},
                   protrusions=protrusions)


def monstera(seed: int = 0, stake: bool = True, leaf_scale: float = 1.0,
             protrusions: list[Protrusion] | None = None) -> Plant:
    b = _Builder("monstera", seed, "stem_monstera")
    rng = b.rng
    b.pot(0.22, 0.125, 0.095, "pot_white")
    az0 = rng.uniform(0, 2 * np.pi)
    stems = []
    for k, (lean, L, r0) in enumerate([(rng.uniform(22, 30), 0.55, 0.0125), (rng.uniform(30, 40), 0.42, 0.0105)]):
        az = az0 + k * rng.uniform(2.0, 2.6)
        d = _dir(Z, np.radians(lean), az)
        base = np.array([0.02 * np.cos(az + np.pi), 0.02 * np.sin(az + np.pi), -0.02])
        pts = grow(base, d, L, 60, rng, wobble=0.3, gravitropism=0.15)
        stems.append(b.stem(pts, _tapered(len(pts), r0, r0 * 0.8)))
    # Aerial-root nubs and leaf nodes as small bumps.
    for sid in stems:
        sg = b.segments[sid]
        for s in np.arange(0.12, sg.length - 0.05, 0.09):
            b.protrusions.append(Protrusion(sid, float(s), float(rng.uniform(0, 6.28)), 0.0015, 0.004))
    n_leaves = int(round(7 * leaf_scale))
    for k in range(n_leaves):
        sid = stems[k % len(stems)]
        sg = b.segments[sid]
        s = sg.length * rng.uniform(0.45, 0.98)
        az = rng.uniform(0, 2 * np.pi)
        p, t, e = _surface_at(sg, s, az)
        d0 = normalize(0.55 * e + 0.8 * t + 0.3 * Z)
        tip, td = b.petiole(p, d0, rng.uniform(0.16, 0.30), 0.0045, "petiole_monstera", droop=1.5)
        d = normalize(td + np.array([0, 0, -0.25]))
        b.leaf(tip, d, _leaf_up(d, e), rng.uniform(0.26, 0.36), rng.uniform(0.22, 0.30), "heart",
               "leaf_monstera", droop=float(rng.uniform(0.5, 0.9)), fold=0.08, n_len=9, n_wid=4,
               slits=3)
    if stake:  # the moss pole stands opposite the stems' lean
        paz = az0 + 1.15 + np.pi
        _stake(b, 0.018, 0.62, material="moss", offset=(0.05 * np.cos(paz), 0.05 * np.sin(paz)))
    return b.build(meta={"d_tof_m": 0.016, "paper_height_m": 1.041, "goal": (0.0, 0.0, 2.5)},
                   protrusions=protrusions)


def ficus(seed: int = 0, stake: bool = False, leaf_scale: float = 1.0,
          protrusions: list[Protrusion] | None = None) -> Plant:
    b = _Builder("ficus", seed, "bark_ficus")
    rng = b.rng
    b.pot(0.28, 0.14, 0.105, "pot_grey")
    t0 = b.trunk(0.05, 1.17, 110, 0.0105, 0.0065, wobble=0.25, gravitropism=0.4)
    ts = b.segments[t0]
    sides = []
    for k in range(2):
        s = ts.length * rng.uniform(0.62 + 0.15 * k, 0.7 + 0.15 * k)
        _, t, _, _, r = ts.frame_at(s)
        d = _dir(t, np.radians(rng.uniform(45, 65)), rng.uniform(0, 2 * np.pi))
        pts = grow(ts.frame_at(s)[0], d, rng.uniform(0.12, 0.2), 20, rng, wobble=0.3, gravitropism=1.2)
        sides.append(b.stem(pts, _tapered(len(pts), 0.0045, 0.0035), t0, s))
    for _ in range(4):  # knots; one above the torque limit
        b.protrusions.append(Protrusion(t0, float(rng.uniform(0.15, 0.6)), float(rng.uniform(0, 6.28)),
                                        float(rng.uniform(0.001, 0.002)), 0.004))
    b.protrusions.append(Protrusion(t0, float(rng.uniform(0.35, 0.5)), float(rng.uniform(0, 6.28)), 0.004, 0.005))
    n_leaves = int(round(22 * leaf_scale))
    k = 0
    for sid, lo, hi, count in [(t0, 0.5, 0.99, n_leaves - 6 * len(sides))] + [(s_, 0.3, 0.95, 6) for s_ in sides]:
        sg = b.segments[sid]
        for i in range(max(0, count)):
            s = sg.length * (lo + (hi - lo) * i / max(1, count - 1))
            k += 1
            az = k * GOLDEN_ANGLE
            p, t, e = _surface_at(sg, s, az)
            d0 = normalize(e + 0.6 * t)
            tip, td = b.petiole(p, d0, rng.uniform(0.025, 0.045), 0.0022, "petiole_ficus", droop=0.3, n=5)
            elev = np.radians(rng.uniform(15, 50))
            d = normalize(np.cos(elev) * normalize(td - np.dot(td, Z) * Z + 1e-6 * e) + np.sin(elev) * Z)
            b.leaf(tip, d, _leaf_up(d, e), rng.uniform(0.24, 0.32), rng.uniform(0.14, 0.19), "fiddle",
                   "leaf_ficus", droop=float(rng.uniform(0.3, 0.7)), fold=0.12, n_len=9, n_wid=3)
    if stake:
        _stake(b, 0.025, 0.8)
    return b.build(meta={"d_tof_m": 0.021, "paper_height_m": 1.524, "goal": (1.0, 1.0, 2.3)},
                   protrusions=protrusions)


def _stake(b: _Builder, dist: float, height: float, material: str = "stake", offset=None):
    off = np.array(offset if offset is not None else (dist, 0.0))
    seg = Segment(-1, -1, [[off[0], off[1], -0.05], [off[0], off[1], height]], [0.004, 0.004])
    if material == "moss":
        seg = Segment(-1, -1, [[off[0], off[1], -0.05], [off[0], off[1], height]], [dist, dist])
    b.add(tube(seg, material, LABEL_OTHER, ds=0.05))
    b.add(sphere(seg.points[-1], seg.radii[-1], material, LABEL_OTHER))


# ----------------------------------------------------------------------------------- bench

def _bench_base(b: _Builder):
    b.base_z = -0.01
    b.add(box([-0.08, -0.08, -0.01], [0.08, 0.08, 0.0], "bench_base", LABEL_OTHER))


def bench_straight(diameter_mm: float, seed: int = 0, length: float = 0.5,
                   protrusions: list[Protrusion] | None = None) -> Plant:
    b = _Builder(f"bench_{diameter_mm:g}mm", seed, "pla")
    _bench_base(b)
    n = int(length / 0.01) + 1
    pts = np.stack([np.zeros(n), np.zeros(n), np.linspace(0, length, n)], 1)
    b.stem(pts, np.full(n, diameter_mm / 2000.0))
    return b.build(meta={"diameter_m": diameter_mm / 1000.0}, protrusions=protrusions)


def bench_junction90(seed: int = 0, diameter_mm: float = 16.0, junction_z: float = 0.30,
                     branch_length: float = 0.25, angle_deg: float = 90.0,
                     protrusions: list[Protrusion] | None = None) -> Plant:
    """A 16 mm vertical stem with one branch leaving at ``angle_deg`` towards +x."""
    b = _Builder("bench_junction90", seed, "pla")
    _bench_base(b)
    r = diameter_mm / 2000.0
    n = 46
    pts = np.stack([np.zeros(n), np.zeros(n), np.linspace(0, 0.45, n)], 1)
    t0 = b.stem(pts, np.full(n, r))
    a = np.radians(angle_deg)
    d = np.array([np.sin(a), 0.0, np.cos(a)])
    m = int(branch_length / 0.01) + 1
    bp = np.array([0, 0, junction_z]) + np.linspace(0, branch_length, m)[:, None] * d
    b.stem(bp, np.full(m, r), t0, junction_z)
    return b.build(meta={"diameter_m": 2 * r, "junction_angle_deg": angle_deg, "junction_z": junction_z},
                   protrusions=protrusions)


def bench_curve50(seed: int = 0, diameter_mm: float = 20.0, radius: float = 0.05,
                  protrusions: list[Protrusion] | None = None) -> Plant:
    """A 20 mm stem: 0.2 m straight up, a 180-degree arc of 50 mm centre-line radius, 0.08 m down."""
    b = _Builder("bench_curve50", seed, "pla")
    _bench_base(b)
    r = diameter_mm / 2000.0
    up = np.stack([np.zeros(21), np.zeros(21), np.linspace(0, 0.2, 21)], 1)
    th = np.linspace(0, np.pi, 64)[1:]
    arc = np.stack([radius - radius * np.cos(th), np.zeros_like(th), 0.2 + radius * np.sin(th)], 1)
    down = np.stack([np.full(9, 2 * radius), np.zeros(9), np.linspace(0.2, 0.12, 9)], 1)[1:]
    pts = np.concatenate([up, arc, down])
    b.stem(pts, np.full(len(pts), r))
    return b.build(meta={"diameter_m": 2 * r, "curvature_radius_m": radius}, protrusions=protrusions)


PRESETS: dict[str, Callable[..., Plant]] = {
    "dracaena": dracaena,
    "olea": olea,
    "monstera": monstera,
    "ficus": ficus,
    "bench_7mm": lambda seed=0, **kw: bench_straight(7, seed, **kw),
    "bench_16mm": lambda seed=0, **kw: bench_straight(16, seed, **kw),
    "bench_20mm": lambda seed=0, **kw: bench_straight(20, seed, **kw),
    "bench_33mm": lambda seed=0, **kw: bench_straight(33, seed, **kw),
    "bench_junction90": bench_junction90,
    "bench_curve50": bench_curve50,
    # the crops the robot is for (issue 20), in sim.crops (which builds on this module)
    "tomato": lambda seed=0, **kw: _crop("tomato")(seed=seed, **kw),
    "pepper": lambda seed=0, **kw: _crop("pepper")(seed=seed, **kw),
    "cucumber": lambda seed=0, **kw: _crop("cucumber")(seed=seed, **kw),
}


def _crop(name: str) -> Callable[..., Plant]:
    from .crops import CROPS

    return CROPS[name]


def list_plants() -> list[str]:
    return list(PRESETS)


def make_plant(name: str, seed: int = 0, **overrides) -> Plant:
    """Build preset ``name`` with ``seed``; ``overrides`` are passed to the preset builder."""
    try:
        fn = PRESETS[name]
    except KeyError:
        raise PlantError(f"unknown plant {name!r}; known: {', '.join(PRESETS)}") from None
    try:
        return fn(seed=int(seed), **overrides)
    except TypeError as e:
        raise PlantError(f"bad options for plant {name!r}: {e}") from None
