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

    @classmethod
    def none(cls) -> "Background":
        return cls(False, False, False, False, False)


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


def make_scene(plant: Plant, background: Background | None = _ROOM, seed: int = 0) -> Scene:
    """Build the ray-casting scene for ``plant``: the default room, ``background=None`` for none.

    ``seed`` picks the lighting and the texture tiles (not the plant: that is the plant's seed)."""
    bg = background if background is not None else Background.none()
    rng = np.random.default_rng(seed + 7919)
    key = normalize(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0]))
    fill = normalize(np.array([-key[0], -key[1], 0.3]))
    lighting = Lighting(key, fill, key=float(rng.uniform(0.6, 0.85)), fill=float(rng.uniform(0.15, 0.3)),
                        ambient=float(rng.uniform(0.22, 0.32)))
    return Scene(plant, list(plant.parts) + room_parts(plant, bg), lighting, seed)
