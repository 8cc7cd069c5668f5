"""The crops the robot is for (issue 20): tomato, pepper and cucumber, with their supports.

Each builder grows a seeded plant with the ``_Builder`` of ``sim.plants``: a green-to-brown stem
of 5-16 mm (``stem_colour``: "green", "brown" or 0..1; ``stem_diameter_mm``), a pot and the
crop's support, labelled 3 "other" (stake, ties, string, post). The defaults for colour and
diameter are always drawn first, so an override changes only what it names: ``tomato(seed=3,
stem_colour="brown")`` has the geometry of ``tomato(seed=3)``.

The main stem (segment 0) carries no branch below 0.44 m, so the robot can climb it from
s = 0.04 for 0.4 m and ``sim.missions.mission_for`` can put a point goal 30 cm up it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from .errors import PlantError
from .frames import normalize
from .materials import STEM_LEVELS
from .meshing import disk, tube
from .plant import LABEL_LEAF, LABEL_OTHER, Plant
from .plants import GOLDEN_ANGLE, Z, _Builder, _dir, _leaf_up, _surface_at, _tapered, grow
from .skeleton import Protrusion, Segment

STEM_DIAMETER_MM = (5.0, 16.0)  # what the presets and overrides may span
R_MIN = STEM_DIAMETER_MM[0] / 2000.0  # no stem or branch tapers below 5 mm


def _taper(n: int, r0: float, r1: float) -> np.ndarray:
    return np.maximum(_tapered(n, r0, r1), R_MIN)
CLEAR_MAIN_STEM_M = 0.44  # no branch leaves the main stem below this arc length
SUPPORTS = ("string", "post")


def _stem_material(drawn: float, stem_colour) -> str:
    """``stem_crop_<k>`` for a colour in [0, 1] (0 green, 1 brown); ``drawn`` when None."""
    if stem_colour is None:
        w = drawn
    elif isinstance(stem_colour, str):
        named = {"green": 0.0, "brown": 1.0}
        if stem_colour not in named:
            raise PlantError(f"stem_colour must be 'green', 'brown' or 0..1, got {stem_colour!r}")
        w = named[stem_colour]
    else:
        w = float(stem_colour)
        if not 0.0 <= w <= 1.0:
            raise PlantError(f"stem_colour must be 'green', 'brown' or 0..1, got {stem_colour!r}")
    return f"stem_crop_{int(round(w * (STEM_LEVELS - 1)))}"


def _stem_radius(drawn_mm: float, stem_diameter_mm) -> float:
    d = drawn_mm if stem_diameter_mm is None else float(stem_diameter_mm)
    lo, hi = STEM_DIAMETER_MM
    if not lo <= d <= hi:
        raise PlantError(f"stem_diameter_mm must be within {lo:g}-{hi:g} mm, got {stem_diameter_mm!r}")
    return d / 2000.0


def _rachis(b: _Builder, base, direction, length: float, radius: float, droop: float, n: int = 12):
    """A leaf stalk (obstacle label) as points, so leaflets can sit along it."""
    pts = grow(base, direction, length, n, b.rng, wobble=0.0, gravitropism=-droop)
    seg = Segment(-1, -1, pts, np.linspace(radius, radius * 0.6, len(pts)))
    b.add(tube(seg, "petiole_crop", LABEL_LEAF, tint=float(b.rng.uniform(-1, 1)), ds=0.008,
               min_ring=6, max_ring=8))
    return pts


def _compound_leaf(b: _Builder, base, direction, length: float, pairs: int, leaflet: float) -> None:
    """Tomato: a rachis with ``pairs`` opposite leaflets and a terminal one."""
    rng = b.rng
    pts = _rachis(b, base, direction, length, 0.0018, droop=float(rng.uniform(0.8, 1.6)))
    for k in range(pairs):
        i = int(round((0.3 + 0.6 * k / max(1, pairs)) * (len(pts) - 1)))
        t = normalize(pts[min(i + 1, len(pts) - 1)] - pts[i - 1])
        side = np.cross(t, Z)
        side = normalize(side) if np.linalg.norm(side) > 0.1 else normalize(np.cross(t, [1.0, 0, 0]))
        for sgn in (1.0, -1.0):
            d = normalize(0.45 * t + sgn * side)
            L = leaflet * rng.uniform(0.7, 1.0) * (0.7 + 0.3 * k / max(1, pairs))
            b.leaf(pts[i], d, _leaf_up(d, Z), L, L * rng.uniform(0.5, 0.65), "ovate", "leaf_tomato",
                   droop=float(rng.uniform(0.2, 0.6)), fold=0.12, n_len=6, n_wid=2)
    t = normalize(pts[-1] - pts[-2])
    b.leaf(pts[-1], t, _leaf_up(t, Z), leaflet * 1.1, leaflet * 0.65, "ovate", "leaf_tomato",
           droop=0.4, fold=0.12, n_len=6, n_wid=2)


def _broad_leaf(b: _Builder, seg: Segment, s: float, az: float, petiole: float, length: float,
                width: float, shape: str, material: str) -> None:
    """A broad blade on a short petiole, leaving the stem at azimuth ``az`` (world)."""
    rng = b.rng
    p, t, e = _surface_at(seg, s, az)
    pts = _rachis(b, p, normalize(e + 0.7 * t), petiole, 0.0022, droop=0.5, n=6)
    td = normalize(pts[-1] - pts[-2])
    elev = np.radians(rng.uniform(-10, 30))
    h = td - np.dot(td, Z) * Z
    h = normalize(h) if np.linalg.norm(h) > 0.05 else e
    d = normalize(np.cos(elev) * h + np.sin(elev) * Z)
    b.leaf(pts[-1], d, _leaf_up(d, e), length, width, shape, material,
           droop=float(rng.uniform(0.3, 0.8)), fold=0.1, n_len=9, n_wid=3)


def _pot(b: _Builder, rng: np.random.Generator) -> None:
    material = "pot_terracotta" if rng.random() < 0.5 else "pot_black"
    b.pot(float(rng.uniform(0.18, 0.24)), float(rng.uniform(0.10, 0.13)), 0.085, material)


def _vertical_rod(b: _Builder, xy, radius: float, z0: float, z1: float, material: str) -> None:
    seg = Segment(-1, -1, [[xy[0], xy[1], z0], [xy[0], xy[1], z1]], [radius, radius])
    b.add(tube(seg, material, LABEL_OTHER, ds=0.05, min_ring=8))
    b.add(disk(z1, radius, material, LABEL_OTHER, n=16, center=xy))


def _tie(b: _Builder, c_stem, r_stem: float, c_stake, r_stake: float, z: float, r_twine: float = 0.0012):
    """A twine loop round stem and stake at height ``z``: the belt (convex hull) of both circles."""
    phi = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = np.stack([np.cos(phi), np.sin(phi)], 1)
    pts = np.concatenate([np.asarray(c_stem[:2]) + (r_stem + r_twine) * ring,
                          np.asarray(c_stake[:2]) + (r_stake + r_twine) * ring])
    hull = pts[ConvexHull(pts).vertices]
    loop = np.concatenate([hull, hull[:1]])
    xyz = np.column_stack([loop, np.full(len(loop), z)])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xyz, axis=0), axis=1) > 1e-5])
    seg = Segment(-1, -1, xyz[keep], np.full(int(keep.sum()), r_twine))
    b.add(tube(seg, "twine", LABEL_OTHER, ds=0.002, min_ring=6, max_ring=6))


def _stem_at_height(seg: Segment, z: float) -> np.ndarray:
    i = int(np.argmin(np.abs(seg.points[:, 2] - z)))
    return seg.points[i]


# ----------------------------------------------------------------------------------- tomato

def tomato(seed: int = 0, stem_colour=None, stem_diameter_mm=None, leaf_scale: float = 1.0,
           stake: bool = True, protrusions: list[Protrusion] | None = None) -> Plant:
    """Greenhouse tomato: one 8-12 mm green stem with nodes every 6-9 cm, a compound leaf at each
    node (2-3 leaflet pairs and a terminal leaflet), side shoots in upper leaf axils, a bamboo
    stake beside it with twine ties every ~22 cm."""
    b = _Builder("tomato", seed, "stem_crop_0")
    rng = b.rng
    b.stem_material = _stem_material(float(rng.uniform(0.0, 0.3)), stem_colour)
    r0 = _stem_radius(float(rng.uniform(8.0, 12.0)), stem_diameter_mm)
    _pot(b, rng)
    L = float(rng.uniform(0.85, 1.0))
    t0 = b.trunk(0.03, L, 90, r0, r0 * 0.6, r_min=R_MIN, wobble=0.12, gravitropism=0.8)
    seg = b.segments[t0]
    az0 = rng.uniform(0, 2 * np.pi)
    nodes = np.arange(0.10, seg.length - 0.05, rng.uniform(0.06, 0.09))
    shoots = 0
    for k, s in enumerate(nodes):
        az = az0 + k * GOLDEN_ANGLE
        # the node: a slight swelling, far below the torque limit
        b.protrusions.append(Protrusion(t0, float(s), float(rng.uniform(0, 6.28)), 0.0007, 0.004))
        p, t, e = _surface_at(seg, float(s), az)
        frac = s / seg.length
        if rng.random() < leaf_scale:
            d = normalize(np.cos(np.radians(rng.uniform(35, 55))) * e + 0.7 * t)
            _compound_leaf(b, p, d, float(rng.uniform(0.16, 0.28) * (1.1 - 0.4 * frac)),
                           int(rng.integers(2, 4)), float(rng.uniform(0.045, 0.07)))
        if s > CLEAR_MAIN_STEM_M + 0.02 and shoots < 2 and rng.random() < 0.5:
            # a side shoot from the leaf axil, just above the leaf
            _, ts, _, _, _ = seg.frame_at(float(s) + 0.01)
            h = normalize(e - np.dot(e, ts) * ts)
            d = normalize(np.cos(np.radians(rng.uniform(35, 50))) * ts + np.sin(np.radians(45)) * h)
            pts = grow(seg.frame_at(float(s) + 0.01)[0], d, float(rng.uniform(0.1, 0.22)), 20, rng,
                       wobble=0.3, gravitropism=1.0)
            sid = b.stem(pts, _taper(len(pts), r0 * 0.5, r0 * 0.35), t0, float(s) + 0.01)
            ss = b.segments[sid]
            for j in range(2):
                s2 = ss.length * (0.45 + 0.4 * j)
                p2, t2, e2 = _surface_at(ss, s2, az + np.pi * j)
                _compound_leaf(b, p2, normalize(e2 + 0.6 * t2), float(rng.uniform(0.08, 0.14)), 2,
                               float(rng.uniform(0.03, 0.045)))
            shoots += 1
    meta = {"d_tof_m": 0.020, "crop": "tomato", "stem_diameter_mm": 2000 * r0}
    if stake:
        # Bamboo stake beside the stem, behind it as seen from the robot's start side (the start
        # normal is world +x for a near-vertical stem), ties every ~22 cm.
        r_k = float(rng.uniform(0.005, 0.007))
        az = np.pi + rng.uniform(-0.5, 0.5)
        u = np.array([np.cos(az), np.sin(az)])
        gap = r0 + r_k + float(rng.uniform(0.012, 0.022))
        top = float(rng.uniform(1.05, 1.25))
        low = seg.points[seg.points[:, 2] < top]
        for _ in range(20):  # keep the stem off the stake all the way up
            c = u * gap
            dmin = np.min(np.linalg.norm(low[:, :2] - c, axis=1) - seg.radii[: len(low)])
            if dmin >= r_k + 0.004:
                break
            gap += r_k + 0.004 - dmin
        c = u * gap
        _vertical_rod(b, c, r_k, b.base_z + 0.02, top, "bamboo")
        for z in np.arange(0.15, min(top, seg.points[-1, 2]) - 0.05, 0.22):
            ps = _stem_at_height(seg, float(z))
            if np.linalg.norm(ps[:2] - c) < 0.08:
                r_here = float(np.interp(z, seg.points[:, 2], seg.radii))
                _tie(b, ps, r_here, c, r_k, float(z))
        meta.update({"support": "stake", "support_xy": (float(c[0]), float(c[1])), "support_radius": r_k})
    return b.build(meta=meta, protrusions=protrusions)


# ----------------------------------------------------------------------------------- pepper

def pepper(seed: int = 0, stem_colour=None, stem_diameter_mm=None, leaf_scale: float = 1.0,
           protrusions: list[Protrusion] | None = None) -> Plant:
    """Sweet pepper: an 8-14 mm green-to-brown main stem that forks dichotomously at 0.44-0.50 m
    (the stem ends in two equal branches), each branch forking again, broad ovate leaves."""
    b = _Builder("pepper", seed, "stem_crop_0")
    rng = b.rng
    b.stem_material = _stem_material(float(rng.uniform(0.0, 0.6)), stem_colour)
    r0 = _stem_radius(float(rng.uniform(8.0, 14.0)), stem_diameter_mm)
    _pot(b, rng)
    L0 = float(rng.uniform(CLEAR_MAIN_STEM_M + 0.01, 0.50))
    t0 = b.trunk(0.03, L0, 50, r0, r0 * 0.85, r_min=R_MIN, wobble=0.2, gravitropism=0.5)
    ts = b.segments[t0]
    az = rng.uniform(0, 2 * np.pi)
    level = [(t0, r0 * 0.85, az)]
    leafy = []
    for depth, (lo, hi) in enumerate([(0.28, 0.42), (0.16, 0.26)]):
        nxt = []
        for pid, rp, a0 in level:
            ps = b.segments[pid]
            for k in range(2):
                d = _dir(ps.T[-1], np.radians(rng.uniform(20, 32)), a0 + k * np.pi + rng.normal(0, 0.15))
                pts = grow(ps.points[-1], d, float(rng.uniform(lo, hi)), 30, rng, wobble=0.3,
                           gravitropism=0.4)
                rc = rp * 0.78
                sid = b.stem(pts, _taper(len(pts), rc, rc * 0.8), pid, ps.length)
                nxt.append((sid, rc * 0.8, a0 + np.pi / 2))
                leafy.append(sid)
        level = nxt
    k = 0
    for s in np.arange(0.14, ts.length - 0.04, rng.uniform(0.07, 0.1)):
        if rng.random() < 0.8 * leaf_scale:
            k += 1
            _broad_leaf(b, ts, float(s), az + k * GOLDEN_ANGLE, float(rng.uniform(0.03, 0.06)),
                        float(rng.uniform(0.09, 0.13)), float(rng.uniform(0.045, 0.065)), "ovate", "leaf_pepper")
    for sid in leafy:
        sg = b.segments[sid]
        for s in np.arange(0.05, sg.length - 0.02, rng.uniform(0.05, 0.07)):
            if rng.random() < leaf_scale:
                k += 1
                _broad_leaf(b, sg, float(s), az + k * GOLDEN_ANGLE, float(rng.uniform(0.03, 0.06)),
                            float(rng.uniform(0.08, 0.13)), float(rng.uniform(0.04, 0.065)), "ovate",
                            "leaf_pepper")
    return b.build(meta={"d_tof_m": 0.020, "crop": "pepper", "stem_diameter_mm": 2000 * r0,
                         "fork_s": float(ts.length)}, protrusions=protrusions)


# ----------------------------------------------------------------------------------- cucumber

def _tendril(b: _Builder, base, direction, length: float, coil_axis=None, coil_r: float = 0.004):
    """A thin tendril (obstacle): a straight reach, then a coil (round ``coil_axis`` = (xy, r)
    when it reached the support, else a free spring)."""
    rng = b.rng
    r = float(rng.uniform(0.0006, 0.0009))
    reach = grow(base, direction, length, 12, rng, wobble=0.8, gravitropism=0.3)
    tip = reach[-1]
    turns = float(rng.uniform(2.5, 4.5))
    th = np.linspace(0, 2 * np.pi * turns, int(24 * turns))
    if coil_axis is not None:
        c, rs = np.asarray(coil_axis[0], float), coil_axis[1] + r
        a0 = np.arctan2(tip[1] - c[1], tip[0] - c[0])
        coil = np.stack([c[0] + rs * np.cos(a0 + th), c[1] + rs * np.sin(a0 + th), tip[2] + 0.004 * th], 1)
    else:
        t = normalize(reach[-1] - reach[-2])
        n = normalize(np.cross(t, Z)) if np.linalg.norm(np.cross(t, Z)) > 0.1 else np.array([1.0, 0, 0])
        bb = np.cross(t, n)
        coil = (tip + coil_r * (np.cos(th)[:, None] - 1) * n + coil_r * np.sin(th)[:, None] * bb
                + 0.0015 * th[:, None] * t)
    pts = np.concatenate([reach, coil[1:]])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-5])
    seg = Segment(-1, -1, pts[keep], np.full(int(keep.sum()), r))
    b.add(tube(seg, "tendril", LABEL_LEAF, tint=float(rng.uniform(-1, 1)), ds=0.002, min_ring=6, max_ring=6))


def cucumber(seed: int = 0, stem_colour=None, stem_diameter_mm=None, leaf_scale: float = 1.0,
             support: str = "string", protrusions: list[Protrusion] | None = None) -> Plant:
    """Cucumber: a 5-10 mm green vine winding loosely round a vertical string (one turn per
    0.35-0.6 m), or tightly round a 40 mm wooden trellis post (``support="post"``), a broad
    palmate leaf on a long petiole and a tendril at every node."""
    if support not in SUPPORTS:
        raise PlantError(f"support must be one of {', '.join(SUPPORTS)}, got {support!r}")
    b = _Builder("cucumber", seed, "stem_crop_0")
    rng = b.rng
    b.stem_material = _stem_material(float(rng.uniform(0.0, 0.2)), stem_colour)
    rv = _stem_radius(float(rng.uniform(5.0, 10.0)), stem_diameter_mm)
    _pot(b, rng)
    if support == "string":
        rs = 0.0012
        a = rs + rv + float(rng.uniform(0.002, 0.010))
        pitch = float(rng.uniform(0.35, 0.6))
    else:
        rs = 0.020
        a = rs + rv + 0.0005
        pitch = float(rng.uniform(0.3, 0.45))
    # The support stands at -x of the vine's base: the helix starts on its +x side, so the
    # robot's start normal (world +x) faces away from the support.
    cxy = np.array([-a, 0.0])
    height = float(rng.uniform(1.0, 1.2))
    n = 160
    z = np.linspace(-0.02, height, n)
    wob = np.cumsum(rng.normal(0, 0.05, n))
    wob = np.convolve(wob - wob.mean(), np.ones(9) / 9, mode="same")
    th = 2 * np.pi * (z + 0.02) / pitch + 0.3 * wob
    ra = a + (np.abs(np.convolve(rng.normal(0, 0.002, n), np.ones(9) / 9, mode="same"))
              if support == "string" else 0.0)
    pts = np.stack([cxy[0] + ra * np.cos(th), cxy[1] + ra * np.sin(th), z], 1)
    t0 = b.stem(pts, _taper(n, rv, rv * 0.7))
    seg = b.segments[t0]
    top = height + 0.2
    if support == "string":
        _vertical_rod(b, cxy, rs, -0.015, top, "string")
    else:
        _vertical_rod(b, cxy, rs, b.base_z + 0.01, top - 0.1, "post_wood")
    for k, s in enumerate(np.arange(0.09, seg.length - 0.05, rng.uniform(0.07, 0.10))):
        p, t, _, _, _ = seg.frame_at(float(s))
        out = p[:2] - cxy
        out_az = float(np.arctan2(out[1], out[0]))
        az = out_az + (1 if k % 2 else -1) * rng.uniform(1.1, 1.7)  # sideways: the string side is inside, the free face out
        if rng.random() < leaf_scale:
            _broad_leaf(b, seg, float(s), az, float(rng.uniform(0.08, 0.15)),
                        float(rng.uniform(0.12, 0.18)), float(rng.uniform(0.14, 0.20)), "palmate", "leaf_cucumber")
        # the tendril leaves the node in the leaf's axil, beside the petiole (not anywhere round the
        # vine); on a string it reaches for it and coils round
        ta = az + float(rng.uniform(-0.4, 0.4))
        base, _, e = _surface_at(seg, float(s) + 0.005, ta)
        if support == "string" and k % 2 == 0:
            to = np.append(cxy - base[:2], 0.0)
            _tendril(b, base, normalize(to + 0.01 * Z + 0.3 * e), float(max(np.linalg.norm(to), 0.004)),
                     (cxy, rs))
        else:
            _tendril(b, base, normalize(e + 0.8 * Z), float(rng.uniform(0.04, 0.09)))
    return b.build(meta={"d_tof_m": 0.020, "crop": "cucumber", "stem_diameter_mm": 2000 * rv,
                         "support": support, "support_xy": (float(cxy[0]), float(cxy[1])),
                         "support_radius": rs, "helix_radius_m": a, "helix_pitch_m": pitch},
                   protrusions=protrusions)


CROPS = {"tomato": tomato, "pepper": pepper, "cucumber": cucumber}
