"""A ray-castable scene: one plant, optionally a room behind it, and the lighting.

Built once per plant (``make_scene``); the camera and the ToF cast rays against it. All parts go
into one Open3D ``RaycastingScene`` (Embree BVH) and into flat per-triangle tables, so a hit's
(geometry id, primitive id) maps to its label, material, tint and texture coordinates in one
gather.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import normalize
from .materials import MATERIAL_ID, MATERIALS, TextureBank
from .meshing import MeshPart, box, quad
from .plant import LABEL_OTHER, Plant


@dataclass
class Background:
    """What stands behind the plant. The paper's lab had a wall, a black curtain, a metal grate
    and ceiling lights: its segmenter had classes for each, so the simulator renders them too.
    They sit beyond the D405's 0.5 m range: they appear in colour, with label 3, and no depth."""

    wall: bool = True
    curtain: bool = True
    grate: bool = True
    light: bool = True
    floor: bool = True
    distance: float = 1.1  # from the plant axis to the walls (m)
    ceiling: float = 2.4  # ceiling height above the pot top (m)
    # A backdrop close behind the plant, inside the D405's range (issue 20): "" none, "wall" a
    # plain wall, "curtain" a striped curtain in vertical folds.
    near: str = ""
    near_distance: float = 0.4  # plant axis to the backdrop (m); a curtain's folds reach +-near_fold
    near_fold: float = 0.0  # fold amplitude (m), curtain only
    near_azimuth: float = np.pi  # direction from the plant axis (rad from +x; pi: behind the start side)
    near_width: float = 2.0  # m

    @classmethod
    def none(cls) -> "Background":
        return cls(False, False, False, False, False)


BACKGROUNDS: dict[str, Background] = {
    "lab": Background(),  # the paper's lab, every surface beyond the D405's range
    "none": Background.none(),
    "wall40": Background(near="wall", near_distance=0.40),
    "wall30": Background(near="wall", near_distance=0.30),
    "wall25": Background(near="wall", near_distance=0.25),
    # folds between 0.30 and 0.45 m from the plant axis
    "curtain_striped": Background(near="curtain", near_distance=0.375, near_fold=0.075),
}


def background(name: str) -> Background:
    """The named background, or one ``SimError`` listing the known names."""
    from .errors import SimError

    if name not in BACKGROUNDS:
        raise SimError(f"unknown background {name!r}; known: {', '.join(BACKGROUNDS)}")
    return BACKGROUNDS[name]


def near_parts(plant: Plant, bg: Background) -> list[MeshPart]:
    """The in-range backdrop: a vertical plane (or folded curtain) facing the plant axis."""
    if not bg.near:
        return []
    if bg.near not in ("wall", "curtain"):
        from .errors import SimError

        raise SimError(f"unknown backdrop {bg.near!r}; known: wall, curtain")
    az = bg.near_azimuth
    out = np.array([np.cos(az), np.sin(az), 0.0])  # from the plant axis to the backdrop
    side = np.array([-np.sin(az), np.cos(az), 0.0])
    zf, h = plant.base_z, bg.ceiling - plant.base_z
    corner = out * bg.near_distance - side * bg.near_width / 2 + np.array([0.0, 0.0, zf])
    if bg.near == "wall":
        return [quad(corner, side * bg.near_width, [0, 0, h], 2, 2, "wall_plain", LABEL_OTHER)]
    fold_w = 0.35  # m per fold
    nu = int(np.ceil(bg.near_width / fold_w * 16)) + 1
    folds = bg.near_width / fold_w
    return [quad(corner, side * bg.near_width, [0, 0, h], nu, 2, "curtain_striped", LABEL_OTHER,
                 offset_fn=lambda a, b: bg.near_fold * np.sin(2 * np.pi * a * folds), normal=out)]


@dataclass
class Lighting:
    key_dir: np.ndarray  # unit vector towards the key light (world)
    fill_dir: np.ndarray
    key: float = 0.75
    fill: float = 0.25
    ambient: float = 0.28
    color: tuple[float, float, float] = (1.0, 0.97, 0.92)
    void: tuple[float, float, float] = (0.55, 0.56, 0.58)  # colour of rays that hit nothing


def room_parts(plant: Plant, bg: Background) -> list[MeshPart]:
    d, zc, zf = bg.distance, bg.ceiling, plant.base_z
    parts: list[MeshPart] = []
    if bg.floor:
        parts.append(quad([-d, -d, zf - 0.001], [2 * d, 0, 0], [0, 2 * d, 0], 2, 2, "floor", LABEL_OTHER))
    if bg.wall:
        h = zc - zf
        parts.append(quad([-d, d, zf], [2 * d, 0, 0], [0, 0, h], 2, 2, "wall", LABEL_OTHER))
        parts.append(quad([-d, -d, zf], [2 * d, 0, 0], [0, 0, h], 2, 2, "wall", LABEL_OTHER))
        parts.append(quad([-d, -d, zc], [2 * d, 0, 0], [0, 2 * d, 0], 2, 2, "wall", LABEL_OTHER))
        if not bg.curtain:
            parts.append(quad([-d, -d, zf], [0, 2 * d, 0], [0, 0, h], 2, 2, "wall", LABEL_OTHER))
        if not bg.grate:
            parts.append(quad([d, -d, zf], [0, 2 * d, 0], [0, 0, h], 2, 2, "wall", LABEL_OTHER))
    if bg.curtain:  # folds: a sinusoidal displacement along the curtain's width
        h = zc - zf
        parts.append(quad([-d, -d, zf], [0, 2 * d, 0], [0, 0, h], 120, 2, "curtain", LABEL_OTHER,
                          offset_fn=lambda a, b: 0.04 * np.sin(2 * np.pi * a * 14) + 0.05,
                          normal=[1.0, 0.0, 0.0]))
    if bg.grate:  # vertical and horizontal bars in front of the +x wall
        h = zc - zf
        if bg.wall:
            parts.append(quad([d, -d, zf], [0, 2 * d, 0], [0, 0, h], 2, 2, "wall", LABEL_OTHER))
        bars = []
        for y in np.arange(-d, d, 0.08):
            bars.append(box([d - 0.06, y, zf], [d - 0.05, y + 0.012, zc], "grate", LABEL_OTHER))
        for z in np.arange(zf, zc, 0.15):
            bars.append(box([d - 0.07, -d, z], [d - 0.06, d, z + 0.012], "grate", LABEL_OTHER))
        parts.extend(bars)
    if bg.light:  # ceiling panels
        for x, y in [(-0.4, -0.3), (0.4, 0.2), (0.0, 0.7)]:
            parts.append(quad([x - 0.3, y - 0.15, zc - 0.01], [0.6, 0, 0], [0, 0.3, 0], 2, 2, "light", LABEL_OTHER))
    return parts


class Scene:
    """Ray-casting scene with flat per-triangle lookup tables."""

    def __init__(self, plant: Plant, parts: list[MeshPart], lighting: Lighting, seed: int):
        import open3d as o3d

        self.plant = plant
        self.lighting = lighting
        self.textures = TextureBank(seed)
        self.rc = o3d.t.geometry.RaycastingScene()
        tri_off, verts, tris, tex, tint, mat, lab = [], [], [], [], [], [], []
        n_tri = n_vert = 0
        for p in parts:
            if p.n_triangles == 0:
                continue
            gid = self.rc.add_triangles(o3d.core.Tensor(p.vertices.astype(np.float32)),
                                        o3d.core.Tensor(p.triangles.astype(np.uint32)))
            assert gid == len(tri_off)
            tri_off.append(n_tri)
            verts.append(p.vertices)
            tris.append(p.triangles + n_vert)
            tex.append(p.tex)
            tint.append(p.tint)
            mat.append(np.full(p.n_triangles, MATERIAL_ID[p.material], np.uint8))
            lab.append(np.full(p.n_triangles, p.label, np.uint8))
            n_tri += p.n_triangles
            n_vert += len(p.vertices)
        self.tri_offset = np.array(tri_off + [n_tri], np.int64)
        self.vertices = np.concatenate(verts).astype(np.float32)
        self.triangles = np.concatenate(tris).astype(np.int64)
        self.tex = np.concatenate(tex).astype(np.float32)
        self.tri_tint = np.concatenate(tint).astype(np.float32)
        self.tri_tex = np.ascontiguousarray(self.tex[self.triangles])  # (T, 3, 2)
        self.tri_material = np.concatenate(mat)
        self.tri_label = np.concatenate(lab)
        self.materials = [(MATERIAL_ID[n], m) for n, m in MATERIALS.items()]
        # The BVH is built lazily on the first query: do it now so the first frame is not slow.
        self.cast(np.zeros((1, 6), np.float32) + np.array([0, 0, 10, 0, 0, 1], np.float32))

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def cast(self, rays: np.ndarray) -> dict:
        import open3d as o3d

        return self.rc.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32)))

    def hit_info(self, ans: dict):
        """From a cast answer: hit mask, global triangle index (−1 on miss), barycentrics."""
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = gid != 4294967295
        pid = ans["primitive_ids"].numpy().astype(np.int64)
        tri = np.where(hit, self.tri_offset[np.where(hit, gid, 0)] + pid, -1)
        return hit, tri

    def first_hit(self, origin, direction, max_dist: float = np.inf):
        """(distance, label) of the first surface along one ray, or (None, 0)."""
        d = normalize(np.asarray(direction, float))
        ans = self.cast(np.concatenate([np.asarray(origin, float), d])[None, :])
        t = float(ans["t_hit"].numpy()[0])
        if not np.isfinite(t) or t > max_dist:
            return None, 0
        _, tri = self.hit_info(ans)
        return t, int(self.tri_label[tri[0]])


_ROOM = Background()


def kelvin_rgb(kelvin: float) -> tuple[float, float, float]:
    """Relative RGB of a black body at ``kelvin`` (Planck's law over three narrow bands at
    610/550/465 nm), normalised so the brightest channel is 1."""
    lam = np.array([610e-9, 550e-9, 465e-9])
    h, c, k = 6.626e-34, 2.998e8, 1.381e-23
    b = 1.0 / (lam ** 5 * (np.exp(h * c / (lam * k * kelvin)) - 1.0))
    b = b / b.max()
    return float(b[0]), float(b[1]), float(b[2])


def make_scene(plant: Plant, background: Background | None = _ROOM, seed: int = 0,
               vary_lighting: bool = False) -> Scene:
    """Build the ray-casting scene for ``plant``: the default room, ``background=None`` for none.

    ``seed`` picks the lighting and the texture tiles (not the plant: that is the plant's seed).
    ``vary_lighting`` also draws the light's strength (x0.55-1.45), colour temperature (2700-
    6500 K) and a key light anywhere above the horizon (the crops' scenes; off for the paper's)."""
    bg = background if background is not None else Background.none()
    rng = np.random.default_rng(seed + 7919)
    key = normalize(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0]))
    fill = normalize(np.array([-key[0], -key[1], 0.3]))
    lighting = Lighting(key, fill, key=float(rng.uniform(0.6, 0.85)), fill=float(rng.uniform(0.15, 0.3)),
                        ambient=float(rng.uniform(0.22, 0.32)))
    if vary_lighting:  # drawn after the fixed lighting's numbers: those stay what they were
        gain = float(rng.uniform(0.55, 1.45))
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(10), np.radians(85))
        lighting.key_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        lighting.fill_dir = normalize(np.array([-lighting.key_dir[0], -lighting.key_dir[1], 0.3]))
        lighting.key *= gain
        lighting.fill *= gain
        lighting.ambient *= float(np.sqrt(gain))
        # the camera's auto white balance takes out about half of the cast (in log terms)
        lighting.color = tuple(float(np.sqrt(c)) for c in kelvin_rgb(float(rng.uniform(2700, 6500))))
    pests = list(plant.pests.parts) if plant.pests is not None else []  # sim/pests.py, after the plant
    return Scene(plant, list(plant.parts) + pests + room_parts(plant, bg) + near_parts(plant, bg), lighting, seed)
