"""Pests on simulated plants: aphid colonies, whiteflies, beetles and caterpillars (issue 25).

``place_pests(plant, PestConfig(density, seed))`` puts pest groups on any plant (the presets and
imported meshes alike: placement reads only the labelled meshes and the skeleton) and returns a
``PestSet``: the ground truth (3D position, organ, side of the leaf, size) and small triangle
meshes (ellipsoid bodies, tube-shaped caterpillars) that ``sim.scene.make_scene`` adds to the
scene, so pests render in RGB and depth like any surface. ``with_pests`` gives the plant with them.

Which side of a leaf is its underside is decided by gravity, not by the mesh's winding (imported
meshes have none to trust): a pest is ``under`` when the outward normal of the surface it sits on
points below the horizon. Each body is dropped onto the surface by a ray along that normal, so
colonies follow folded and curved blades and never float.

``pest_views(scene, pests, intrinsics, T_world_camera)`` is the image-space truth of one frame:
per pest that is the first surface on at least one pixel, its box and pixel count (rays are cast
only inside each pest's projected bounding sphere, so the cost is per pest, not per frame).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .errors import PlantError
from .frames import any_perpendicular, normalize
from .materials import MATERIAL_ID, MATERIALS
from .meshing import MeshPart, grid_triangles, merge, sphere, tube
from .plant import LABEL_LEAF, LABEL_STEM, Plant
from .skeleton import Segment

PEST_KINDS = ("aphid", "whitefly", "beetle", "caterpillar")
SIDES = ("under", "upper", "stem")
ORGANS = ("leaf", "stem", "petiole")


@dataclass(frozen=True)
class PestKind:
    """Size, colours, group size and hosts of one kind (the issue's figures)."""

    body_mm: tuple[float, float]  # body length range
    group: tuple[int, int]  # bodies per group (colony), inclusive
    spread_mm: tuple[float, float]  # colony radius range on the surface (0: one body)
    materials: tuple[str, ...]  # one drawn per group
    under_share: float  # share of groups on the underside of a leaf
    stem_share: float  # share of groups on stems (the rest on leaves)
    width: float = 0.55  # body width / length
    height: float = 0.4  # body height / length


KINDS: dict[str, PestKind] = {
    "aphid": PestKind((1.0, 3.0), (6, 30), (3.0, 9.0), ("pest_aphid_green", "pest_aphid_black"), 0.85, 0.1),
    "whitefly": PestKind((1.0, 2.0), (3, 14), (3.0, 10.0), ("pest_whitefly",), 0.9, 0.0, 0.45, 0.35),
    "beetle": PestKind((5.0, 7.0), (1, 1), (0.0, 0.0), ("pest_beetle",), 0.6, 0.25, 0.55, 0.4),
    # caterpillars lie along stems and leaf midribs; ``width`` is the body diameter / length
    "caterpillar": PestKind((10.0, 60.0), (1, 1), (0.0, 0.0), ("pest_caterpillar",), 0.7, 0.5, 0.14, 0.14),
}
PEST_MATERIALS = tuple(sorted({m for k in KINDS.values() for m in k.materials}))
COLOUR_OF = {"pest_aphid_green": "green", "pest_aphid_black": "black", "pest_whitefly": "white",
             "pest_beetle": "striped", "pest_caterpillar": "green"}


@dataclass
class PestConfig:
    """Where and how many: ``density`` pest groups per square decimetre of leaf blade (one side),
    ``seed`` the draw; ``mix`` the kinds' relative frequencies. Density 0: no pests."""

    density: float = 0.5
    seed: int = 0
    mix: dict[str, float] = field(default_factory=lambda: {"aphid": 0.4, "whitefly": 0.25, "beetle": 0.15,
                                                           "caterpillar": 0.2})
    max_groups: int = 400

    def validate(self) -> None:
        if not (np.isfinite(self.density) and self.density >= 0):
            raise PlantError(f"pest density must be >= 0 groups per dm^2, got {self.density!r}")
        bad = [k for k in self.mix if k not in KINDS]
        if bad or not self.mix or any(not (w >= 0) for w in self.mix.values()) or sum(self.mix.values()) <= 0:
            raise PlantError(f"pest mix needs non-negative weights over {', '.join(PEST_KINDS)}, got {self.mix!r}")


@dataclass(frozen=True)
class Pest:
    """Ground truth of one group: a colony of aphids or whiteflies, one beetle, one caterpillar."""

    id: int
    kind: str
    position: np.ndarray  # (3,) world, the centroid of the bodies on the surface
    normal: np.ndarray  # (3,) outward normal of the side it sits on
    organ: str  # leaf | stem | petiole
    side: str  # under | upper (leaves and petioles), stem
    size_m: float  # body length (mean over the colony)
    bodies: int
    extent_m: float  # radius of the group about ``position`` (bodies included)
    colour: str

    def as_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "position": [round(float(x), 5) for x in self.position],
                "organ": self.organ, "side": self.side, "size_mm": round(self.size_m * 1000, 2),
                "bodies": self.bodies, "extent_mm": round(self.extent_m * 1000, 2), "colour": self.colour}


@dataclass
class PestSet:
    """The pests of one plant: truth, meshes (one part per material) and per-triangle pest ids."""

    pests: list[Pest]
    parts: list[MeshPart]
    tri_pest: dict[str, np.ndarray]  # material -> pest id of each triangle of that part
    config: PestConfig
    _centres: list[np.ndarray] = field(default_factory=list, repr=False)  # per pest: (k, 4) x y z radius

    def __len__(self) -> int:
        return len(self.pests)

    def counts(self) -> dict[str, int]:
        return {k: sum(p.kind == k for p in self.pests) for k in PEST_KINDS}

    def summary(self) -> dict:
        """For ``stembot sim info``: groups per kind and side, and each pest."""
        sides = {s: sum(p.side == s for p in self.pests) for s in SIDES}
        return {"density_per_dm2": self.config.density, "seed": self.config.seed, "groups": len(self.pests),
                "by_kind": self.counts(), "by_side": sides,
                "bodies": int(sum(p.bodies for p in self.pests))}


# ------------------------------------------------------------------------------------ geometry

def ellipsoid(center, axis, normal, length: float, width: float, height: float, material: str, label: int,
              tint: float = 0.0, n_lat: int = 6, n_lon: int = 8) -> MeshPart:
    """A body: an ellipsoid with its long axis along ``axis``, its height along ``normal``.

    Texture u runs round the long axis (metres of girth), v along it: a ``stripes`` material
    gives stripes that run the body's length, as a striped cucumber beetle's do."""
    x = normalize(np.asarray(axis, float))
    z = np.asarray(normal, float)
    z = normalize(z - np.dot(z, x) * x)
    y = np.cross(z, x)
    th = np.linspace(0, np.pi, n_lat + 1)  # along the axis
    ph = np.linspace(0, 2 * np.pi, n_lon + 1)  # round it
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    a, b, c = length / 2, width / 2, height / 2
    local = np.stack([a * np.cos(TH), b * np.sin(TH) * np.cos(PH), c * np.sin(TH) * np.sin(PH)], -1).reshape(-1, 3)
    V = np.asarray(center, float) + local @ np.stack([x, y, z])
    girth = np.pi * (b + c)
    tex = np.stack([PH.ravel() / (2 * np.pi) * girth, (np.cos(TH.ravel()) + 1) * a], 1)
    tris = grid_triangles(n_lon + 1, n_lat + 1)
    return MeshPart(material, label, V, tris, tex.astype(np.float32), np.full(len(tris), tint, np.float32))


class _Surface:
    """The plant's own surfaces (no pests, no room) for dropping bodies onto them."""

    def __init__(self, plant: Plant):
        import open3d as o3d

        self.rc = o3d.t.geometry.RaycastingScene()
        self.labels: list[int] = []
        self.materials: list[str] = []
        for p in plant.parts:
            if p.n_triangles == 0:
                continue
            self.rc.add_triangles(o3d.core.Tensor(p.vertices.astype(np.float32)),
                                  o3d.core.Tensor(p.triangles.astype(np.uint32)))
            self.labels.append(p.label)
            self.materials.append(p.material)

    def drop(self, points: np.ndarray, normal: np.ndarray, lift: float = 0.004):
        """Cast from ``points + lift * normal`` along ``-normal``: (hit mask, hit points, normals
        facing ``normal``'s side, geometry ids)."""
        import open3d as o3d

        n = np.broadcast_to(normalize(np.asarray(normal, float)), points.shape)
        rays = np.concatenate([points + lift * n, -n], 1).astype(np.float32)
        ans = self.rc.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(float)
        hit = np.isfinite(t) & (t < 2 * lift)
        pts = rays[:, :3] + np.where(hit, t, 0.0)[:, None] * rays[:, 3:]  # a miss stays at its start
        nrm = ans["primitive_normals"].numpy().astype(float)
        flip = np.einsum("ij,ij->i", nrm, n) < 0
        nrm[flip] *= -1
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        return hit, pts, nrm, gid


def _organ_of(material: str, label: int) -> str:
    if label == LABEL_STEM:
        return "stem"
    return "leaf" if MATERIALS[material].texture == "leaf" else "petiole"


def _tri_table(parts: list[MeshPart]):
    """Triangles, normals, areas and organs of the candidate host surfaces."""
    tri, nrm, area, organ = [], [], [], []
    for p in parts:
        v = p.vertices[p.triangles]
        c = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        a = 0.5 * np.linalg.norm(c, axis=1)
        ok = a > 1e-12
        tri.append(v[ok])
        nrm.append(c[ok] / (2 * a[ok, None]))
        area.append(a[ok])
        organ += [_organ_of(p.material, p.label)] * int(ok.sum())
    if not tri:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.array([], dtype=object)
    return np.concatenate(tri), np.concatenate(nrm), np.concatenate(area), np.array(organ, dtype=object)


def _midribs(plant: Plant) -> list[tuple[np.ndarray, np.ndarray]]:
    """Leaf midribs as (points (k, 3), vertex normals (k, 3)): the procedural leaves' texture
    coordinates run along the midrib (u) and across it (v), so the midrib is the v = 0 line."""
    out = []
    for p in plant.parts:
        if p.label != LABEL_LEAF or MATERIALS[p.material].texture != "leaf":
            continue
        v = p.vertices[p.triangles]
        fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        vn = np.zeros_like(p.vertices)
        for k in range(3):
            np.add.at(vn, p.triangles[:, k], fn)
        idx = np.flatnonzero(np.abs(p.tex[:, 1]) < 1e-9)
        if len(idx) < 3:
            continue
        u = p.tex[idx, 0]
        starts = np.flatnonzero(np.concatenate([[True], np.diff(u) <= 0]))
        for a, b in zip(starts, np.concatenate([starts[1:], [len(idx)]])):
            run = idx[a:b]
            if len(run) >= 3 and abs(float(p.tex[run[0], 0])) < 1e-9:
                out.append((p.vertices[run], normalize(vn[run] + 1e-12)))
    return out


def _side_normal(n: np.ndarray, under: bool) -> np.ndarray:
    """The normal of the wanted side of a two-sided blade: pointing down for the underside."""
    return -n if (n[2] > 0) == under else n


def _side_of(organ: str, normal: np.ndarray) -> str:
    return "stem" if organ == "stem" else ("under" if normal[2] < 0 else "upper")


def place_pests(plant: Plant, config: PestConfig | None = None) -> PestSet:
    """Put pest groups on ``plant`` by ``config`` (seeded: the same plant and config always give
    the same pests). Raises ``PlantError`` for a bad config or a plant with no leaf or stem."""
    cfg = config or PestConfig()
    cfg.validate()
    rng = np.random.default_rng([int(cfg.seed), 25])
    leaves = [p for p in plant.parts if p.label == LABEL_LEAF]
    blades = [p for p in leaves if MATERIALS[p.material].texture == "leaf"] or leaves
    stems = [p for p in plant.parts if p.label == LABEL_STEM]
    if not leaves and not stems:
        raise PlantError(f"plant {plant.name!r} has no leaf or stem surfaces to put pests on")
    # density is per dm^2 of leaf (blades are two-sided sheets: one side); a leafless plant (the
    # bench stems) carries its pests on its stems, at the same density per dm^2 of bark
    area_dm2 = (sum(p.area() for p in blades) / 2 if blades else sum(p.area() for p in stems)) * 100
    n = min(int(round(cfg.density * area_dm2)), cfg.max_groups)
    if cfg.density > 0:
        n = max(n, 1)
    kinds = list(cfg.mix)
    w = np.array([cfg.mix[k] for k in kinds], float)
    drawn = rng.choice(len(kinds), size=n, p=w / w.sum()) if n else np.zeros(0, int)
    leaf_tab, stem_tab = _tri_table(blades), _tri_table(stems)
    ribs = _midribs(plant)
    surf = _Surface(plant)
    bodies: dict[str, list[MeshPart]] = {}
    owners: dict[str, list[np.ndarray]] = {}
    pests: list[Pest] = []
    centres: list[np.ndarray] = []
    for kind_i in drawn:
        name = kinds[int(kind_i)]
        kind = KINDS[name]
        for _ in range(8):  # a few tries: a colony drawn at a leaf's very edge may not fit
            got = _one(name, kind, rng, leaf_tab, stem_tab, ribs, plant, surf)
            if got is not None:
                break
        if got is None:
            continue
        organ, normal, mesh_parts, cents, size = got
        pid = len(pests)
        pos = cents[:, :3].mean(0)
        ext = float(np.max(np.linalg.norm(cents[:, :3] - pos, axis=1) + cents[:, 3]))
        mat = mesh_parts[0].material
        n_bodies = 1 if name == "caterpillar" else len(cents)  # a caterpillar's centres are its spine
        pests.append(Pest(pid, name, pos, normal, organ, _side_of(organ, normal), size, n_bodies, ext,
                          COLOUR_OF[mat]))
        centres.append(cents)
        for mp in mesh_parts:
            bodies.setdefault(mp.material, []).append(mp)
            owners.setdefault(mp.material, []).append(np.full(mp.n_triangles, pid, np.int64))
    parts = [merge(bodies[m]) for m in sorted(bodies)]
    tri_pest = {m: np.concatenate(owners[m]) for m in sorted(owners)}
    return PestSet(pests, parts, tri_pest, cfg, centres)


def _one(name: str, kind: PestKind, rng, leaf_tab, stem_tab, ribs, plant: Plant, surf: _Surface):
    """One group: (organ, normal, mesh parts, body centres (k, 4: xyz, radius), body length) or None."""
    mat = kind.materials[int(rng.integers(len(kind.materials)))]
    tint = float(rng.uniform(-1, 1))
    on_stem = (rng.random() < kind.stem_share or len(leaf_tab[0]) == 0) and len(stem_tab[0]) > 0
    under = rng.random() < kind.under_share
    if name == "caterpillar":
        return _caterpillar(kind, mat, tint, rng, on_stem or not ribs, under, plant, ribs)
    tri, nrm, area, organ = stem_tab if on_stem else leaf_tab
    if len(tri) == 0:
        return None
    i = int(rng.choice(len(tri), p=area / area.sum()))
    a, b = rng.random(2)
    if a + b > 1:
        a, b = 1 - a, 1 - b
    p0 = tri[i, 0] + a * (tri[i, 1] - tri[i, 0]) + b * (tri[i, 2] - tri[i, 0])
    n0 = nrm[i] if on_stem else _side_normal(nrm[i], under)
    if on_stem:  # the outward side of the stem tube
        sid, s, _ = plant.skeleton.closest(p0) if plant.skeleton is not None else (-1, 0.0, 0.0)
        if sid >= 0:
            ax, tan = plant.skeleton[sid].frame_at(s)[:2]
            n0 = normalize((p0 - ax) - np.dot(p0 - ax, tan) * tan)
    k = int(rng.integers(kind.group[0], kind.group[1] + 1))
    spread = rng.uniform(*kind.spread_mm) / 1000
    t1 = any_perpendicular(n0)
    t2 = np.cross(n0, t1)
    r = spread * np.sqrt(rng.random(k))
    ang = rng.uniform(0, 2 * np.pi, k)
    pts = p0 + (r * np.cos(ang))[:, None] * t1 + (r * np.sin(ang))[:, None] * t2
    if k == 1:
        pts = p0[None, :]
    hit, hp, hn, _ = surf.drop(pts, n0)
    if not hit[0] and k == 1 or hit.sum() < max(1, (k + 1) // 2):
        return None
    hp, hn = hp[hit], hn[hit]
    lengths = rng.uniform(*kind.body_mm, len(hp)) / 1000
    parts, cents = [], []
    label = LABEL_STEM if on_stem else LABEL_LEAF
    for q, nq, L in zip(hp, hn, lengths):
        e1 = any_perpendicular(nq)
        phi = rng.uniform(0, 2 * np.pi)
        axis = np.cos(phi) * e1 + np.sin(phi) * np.cross(nq, e1)
        hgt = kind.height * L
        c = q + nq * (hgt / 2 * 0.9)  # resting on the surface, a hair into it against z-fighting
        parts.append(ellipsoid(c, axis, nq, L, kind.width * L, hgt, mat, label, tint))
        cents.append(np.concatenate([c, [L / 2]]))
    organ_name = "stem" if on_stem else str(organ[i])
    return organ_name, normalize(hn.mean(0)), parts, np.array(cents), float(lengths.mean())


def _caterpillar(kind: PestKind, mat: str, tint: float, rng, on_stem: bool, under: bool, plant: Plant, ribs):
    """A tube lying along a stem or a leaf midrib, tapered at both ends, capped with spheres."""
    L = float(rng.uniform(*kind.body_mm)) / 1000
    rc = kind.width * L / 2
    if on_stem:
        if plant.skeleton is None:
            return None
        segs = [s for s in plant.skeleton.segments if s.length > L * 1.2]
        if not segs:
            return None
        seg = segs[int(rng.integers(len(segs)))]
        s0 = float(rng.uniform(0.05 * seg.length, seg.length - L * 1.1))
        ang = float(rng.uniform(0, 2 * np.pi))
        ss = np.linspace(s0, s0 + L, 12)
        pts, nrm = [], []
        for s in ss:
            e, p, _, r = seg.radial(s, ang)
            pts.append(p + (r + rc * 0.9) * e)
            nrm.append(e)
        pts, nrm = np.array(pts), np.array(nrm)
        organ, label = "stem", LABEL_LEAF
    else:
        pts0, nrm0 = ribs[int(rng.integers(len(ribs)))]
        d = np.linalg.norm(np.diff(pts0, axis=0), axis=1)
        s = np.concatenate([[0], np.cumsum(d)])
        if s[-1] < L * 1.1:
            return None
        s0 = float(rng.uniform(0.05 * s[-1], s[-1] - L * 1.05))
        ss = np.linspace(s0, s0 + L, 12)
        base = np.stack([np.interp(ss, s, pts0[:, k]) for k in range(3)], 1)
        nrm = normalize(np.stack([np.interp(ss, s, nrm0[:, k]) for k in range(3)], 1))
        mid = nrm[len(nrm) // 2]
        if (mid[2] > 0) == under:
            nrm = -nrm
        pts = base + nrm * rc * 0.9
        organ, label = "leaf", LABEL_LEAF
    prof = np.sqrt(np.clip(np.sin(np.pi * np.linspace(0.04, 0.96, len(ss))), 0.35, 1.0))
    seg_c = Segment(0, -1, pts, rc * prof)
    body = tube(seg_c, mat, label, tint, ds=max(L / 24, 0.001), min_ring=8, max_ring=12, ring_pitch=0.002)
    caps = [sphere(pts[0], rc * prof[0], mat, label, tint, 4, 8), sphere(pts[-1], rc * prof[-1], mat, label, tint, 4, 8)]
    mid = len(pts) // 2
    cents = np.concatenate([pts, np.full((len(pts), 1), rc)], 1)
    return organ, normalize(nrm[mid]), [body] + caps, cents, L


def with_pests(plant: Plant, config: PestConfig | None = None) -> Plant:
    """A copy of ``plant`` carrying pests (``plant.pests``); its own meshes are untouched."""
    return dataclasses.replace(plant, pests=place_pests(plant, config))


# ------------------------------------------------------------------------------ image truth

@dataclass(frozen=True)
class PestView:
    """One pest as one frame sees it: its box (x0, y0, x1, y1 pixels, inclusive-exclusive), the
    number of pixels on which it is the first surface, and its mean depth there."""

    pest_id: int
    kind: str
    box: tuple[int, int, int, int]
    pixels: int
    depth_m: float


def scene_pest_ids(scene, pests: PestSet) -> np.ndarray:
    """Pest id of every triangle of ``scene`` (-1: not a pest): pest parts are one per material,
    so a material's triangles in the scene are that part's, in its order."""
    out = np.full(scene.n_triangles, -1, np.int64)
    for m, ids in pests.tri_pest.items():
        idx = np.flatnonzero(scene.tri_material == MATERIAL_ID[m])
        if len(idx) != len(ids):
            raise PlantError(f"scene holds {len(idx)} triangles of {m}, the pest set {len(ids)}: "
                             "build the scene from the plant that carries these pests")
        out[idx] = ids
    return out


def pest_views(scene, pests: PestSet, intrinsics, T_world_camera: np.ndarray, min_pixels: int = 1,
               max_depth_m: float = 0.5) -> list[PestView]:
    """The pests visible in one frame, by casting rays inside each pest's projected bounds."""
    ids = getattr(scene, "_pest_ids", None)
    if ids is None:
        ids = scene._pest_ids = scene_pest_ids(scene, pests)
    T = np.asarray(T_world_camera, float)
    R, t = T[:3, :3], T[:3, 3]
    k = intrinsics
    out = []
    for p, cents in zip(pests.pests, pests._centres):
        pc = (cents[:, :3] - t) @ R  # camera frame
        z = pc[:, 2]
        if not np.any(z > 1e-3) or np.min(z[z > 1e-3]) > max_depth_m:
            continue
        zc = np.maximum(z, 1e-3)
        u = k.fx * pc[:, 0] / zc + k.cx
        v = k.fy * pc[:, 1] / zc + k.cy
        pad = k.fx * cents[:, 3] / zc + 1
        x0, x1 = int(np.floor(np.min(u - pad))), int(np.ceil(np.max(u + pad))) + 1
        y0, y1 = int(np.floor(np.min(v - pad))), int(np.ceil(np.max(v + pad))) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, k.width), min(y1, k.height)
        if x0 >= x1 or y0 >= y1 or (x1 - x0) * (y1 - y0) > 250_000:
            continue
        uu, vv = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
        d = np.stack([(uu.ravel() - k.cx) / k.fx, (vv.ravel() - k.cy) / k.fy, np.ones(uu.size)], 1) @ R.T
        rays = np.concatenate([np.broadcast_to(t, d.shape), d], 1)
        ans = scene.cast(rays)
        hit, tri = scene.hit_info(ans)
        zt = ans["t_hit"].numpy()
        mine = hit & (ids[np.where(hit, tri, 0)] == p.id) & (zt <= max_depth_m)
        if mine.sum() < min_pixels:
            continue
        ys, xs = np.divmod(np.flatnonzero(mine), x1 - x0)
        out.append(PestView(p.id, p.kind, (x0 + int(xs.min()), y0 + int(ys.min()), x0 + int(xs.max()) + 1,
                                           y0 + int(ys.max()) + 1), int(mine.sum()), float(zt[mine].mean())))
    return out


def views_of_pests(pests: PestSet, n: int, seed: int = 0, distance_m: tuple[float, float] = (0.05, 0.25),
                   cone_deg: float = 35.0) -> list[np.ndarray]:
    """``n`` camera poses (T_world_camera, OpenCV axes) each looking at a pest from the side it
    sits on, at a distance drawn from ``distance_m`` and within ``cone_deg`` of its normal, with
    a random roll: the views an inspection wants, for the detector's tests and bench."""
    if not pests.pests:
        return []
    rng = np.random.default_rng([int(seed), 2501])
    out = []
    for i in range(int(n)):
        p = pests.pests[int(rng.integers(len(pests.pests)))]
        tilt = np.radians(cone_deg) * np.sqrt(rng.random())
        e1 = any_perpendicular(p.normal)
        az = rng.uniform(0, 2 * np.pi)
        view = normalize(np.cos(tilt) * p.normal + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * np.cross(p.normal, e1)))
        z = -view  # the camera looks back at the pest
        x = any_perpendicular(z)
        roll = rng.uniform(0, 2 * np.pi)
        x = np.cos(roll) * x + np.sin(roll) * np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
        T[:3, 3] = p.position + view * rng.uniform(*distance_m)
        out.append(T)
    return out
