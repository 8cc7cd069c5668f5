"""Triangle-mesh builders for stems, leaves, pots and the room (vectorised numpy).

Every builder returns a ``MeshPart``: vertices, triangles, per-vertex texture coordinates in
metres (so textures keep their physical scale on thick and thin stems alike) and a per-triangle
tint in [-1, 1] that the renderer turns into colour variation between organs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import normalize
from .skeleton import Protrusion, Segment


@dataclass
class MeshPart:
    material: str  # key into sim.materials.MATERIALS
    label: int  # ground-truth label id: 1 stem, 2 leaf/petiole, 3 other
    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int32
    tex: np.ndarray  # (V, 2) float32, metres
    tint: np.ndarray  # (T,) float32 in [-1, 1]

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def area(self) -> float:
        v = self.vertices[self.triangles]
        return float(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum())


def merge(parts: list[MeshPart]) -> MeshPart:
    """Concatenate parts of one material and label."""
    if len(parts) == 1:
        return parts[0]
    offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return MeshPart(
        parts[0].material,
        parts[0].label,
        np.concatenate([p.vertices for p in parts]),
        np.concatenate([p.triangles + o for p, o in zip(parts, offs)]).astype(np.int32),
        np.concatenate([p.tex for p in parts]).astype(np.float32),
        np.concatenate([p.tint for p in parts]).astype(np.float32),
    )


def grid_triangles(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of an nu x nv vertex grid (row-major, u fastest)."""
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1))
    a = (j * nu + i).ravel()
    b, c, d = a + 1, a + nu, a + nu + 1
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)


def _sample_frames(seg: Segment, s: np.ndarray):
    P = np.stack([np.interp(s, seg.s, seg.points[:, k]) for k in range(3)], 1)
    T = normalize(np.stack([np.interp(s, seg.s, seg.T[:, k]) for k in range(3)], 1))
    N = np.stack([np.interp(s, seg.s, seg.N[:, k]) for k in range(3)], 1)
    N = normalize(N - np.einsum("ij,ij->i", N, T)[:, None] * T)
    B = np.cross(T, N)
    R = np.interp(s, seg.s, seg.radii)
    return P, T, N, B, R


def tube(seg: Segment, material: str, label: int, tint: float = 0.0, ds: float = 0.004,
         bumps: list[Protrusion] = (), s0: float = 0.0, min_ring: int = 12,
         max_ring: int = 32, ring_pitch: float = 0.003) -> MeshPart:
    """A tube around a segment's axis, with bumps as Gaussian radius modulations."""
    n = max(2, int(np.ceil((seg.length - s0) / ds)) + 1)
    s = np.linspace(s0, seg.length, n)
    P, T, N, B, R = _sample_frames(seg, s)
    K = int(np.clip(round(2 * np.pi * R.max() / ring_pitch), min_ring, max_ring))
    phi = np.linspace(0, 2 * np.pi, K + 1)  # seam vertex duplicated for the texture
    rad = np.repeat(R[:, None], K + 1, 1)
    for b in bumps:
        da = np.angle(np.exp(1j * (phi[None, :] - b.angle)))
        g = ((s[:, None] - b.s) ** 2 + (R[:, None] * da) ** 2) / (2 * b.width ** 2)
        rad = rad + b.height * np.exp(-g)
    e = np.cos(phi)[None, :, None] * N[:, None, :] + np.sin(phi)[None, :, None] * B[:, None, :]
    V = (P[:, None, :] + rad[..., None] * e).reshape(-1, 3)
    tex = np.stack([np.broadcast_to(phi[None, :] * R[:, None], rad.shape),
                    np.broadcast_to(s[:, None], rad.shape)], -1).reshape(-1, 2)
    tris = grid_triangles(K + 1, n)
    return MeshPart(material, label, V, tris, tex.astype(np.float32),
                    np.full(len(tris), tint, np.float32))


def sphere(center, radius: float, material: str, label: int, tint: float = 0.0,
           n_lat: int = 8, n_lon: int = 14) -> MeshPart:
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon + 1)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    V = np.asarray(center, float) + radius * d
    tex = np.stack([PH.ravel() * radius, TH.ravel() * radius], 1)
    tris = grid_triangles(n_lon + 1, n_lat + 1)
    return MeshPart(material, label, V, tris, tex.astype(np.float32), np.full(len(tris), tint, np.float32))


LEAF_SHAPES = ("lanceolate", "strap", "heart", "fiddle", "ovate", "palmate")


def leaf_outline(shape: str, t: np.ndarray) -> np.ndarray:
    """Half-width profile (0..1) along the midrib for a leaf shape."""
    t = np.clip(t, 0, 1)
    if shape == "lanceolate":  # olive: narrow, pointed both ends
        return np.sin(np.pi * t) ** 0.9
    if shape == "strap":  # dracaena: long, nearly parallel edges, pointed tip
        return np.minimum(1.0, 4 * t) * (1 - t ** 3) ** 0.8
    if shape == "heart":  # monstera: broad near the base, lobed base
        return np.sin(np.pi * (0.12 + 0.88 * t)) ** 0.6 * (1 - 0.15 * t)
    if shape == "fiddle":  # ficus lyrata: obovate, widest near the tip
        return np.sin(np.pi * t ** 0.75) ** 0.7 * (0.6 + 0.4 * t)
    if shape == "ovate":  # tomato leaflets, pepper: widest below the middle, pointed tip
        return np.sin(np.pi * t ** 1.25) ** 0.8
    if shape == "palmate":  # cucumber: broad, cordate base, three to five shallow lobes
        return (np.sin(np.pi * (0.08 + 0.92 * t)) ** 0.5) * (0.82 + 0.18 * np.cos(5 * np.pi * t)) * (1 - 0.5 * t ** 3)
    raise ValueError(f"unknown leaf shape {shape!r}; known: {LEAF_SHAPES}")


def leaf(origin, direction, up, length: float, width: float, shape: str, material: str,
         label: int = 2, tint: float = 0.0, droop: float = 0.4, fold: float = 0.15,
         n_len: int = 7, n_wid: int = 3, slits: int = 0, rng: np.random.Generator | None = None) -> MeshPart:
    """A leaf blade from its base ``origin`` along ``direction``.

    ``up`` is the blade's upper-side normal before bending; ``droop`` bends the midrib
    downwards (radians over the length) as gravity does; ``fold`` raises the edges into a V
    (fraction of the half-width); ``slits`` cut Monstera-like fenestrations into the blade.
    """
    x = normalize(np.asarray(direction, float))
    z = np.asarray(up, float)
    z = normalize(z - np.dot(z, x) * x)
    y = np.cross(z, x)
    t = np.linspace(0, 1, n_len)
    w = np.linspace(-1, 1, 2 * n_wid + 1)
    hw = leaf_outline(shape, t) * width / 2
    # Midrib curve in the (x, z) plane: the tangent turns down by droop * t.
    ang = droop * t
    dl = length / (n_len - 1)
    mx = np.concatenate([[0], np.cumsum(np.cos(ang[:-1]) * dl)])
    mz = np.concatenate([[0], np.cumsum(-np.sin(ang[:-1]) * dl)])
    TT, WW = np.meshgrid(np.arange(n_len), w, indexing="ij")
    across = WW * hw[TT]
    lift = fold * np.abs(WW) * hw[TT]
    # The blade normal turns with the midrib tangent.
    nxz = np.stack([np.sin(ang), np.cos(ang)], 1)  # (n_len, 2) normal in (x, z)
    px = mx[TT] + lift * nxz[TT, 0]
    pz = mz[TT] + lift * nxz[TT, 1]
    V = (np.asarray(origin, float) + px[..., None] * x + across[..., None] * y + pz[..., None] * z)
    V = V.reshape(-1, 3)
    tex = np.stack([(TT * dl).ravel(), across.ravel()], 1)
    nu = 2 * n_wid + 1
    tris = grid_triangles(nu, n_len)
    if slits and rng is not None:
        # Remove thin rows of cells between the edge and the midrib (Monstera fenestrations).
        cell_row = np.concatenate([np.repeat(np.arange(n_len - 1), nu - 1)] * 2)
        cell_col = np.concatenate([np.tile(np.arange(nu - 1), n_len - 1)] * 2)
        keep = np.ones(len(tris), bool)
        rows = rng.choice(np.arange(2, n_len - 2), size=min(slits, n_len - 4), replace=False)
        for r in rows:
            side = cell_col >= n_wid if rng.random() < 0.5 else cell_col < n_wid
            edge = (cell_col <= 0) | (cell_col >= nu - 2) | (np.abs(cell_col - n_wid + 0.5) > 1.0)
            keep &= ~((cell_row == r) & side & edge)
        tris = tris[keep]
    return MeshPart(material, label, V, tris, tex.astype(np.float32), np.full(len(tris), tint, np.float32))


def frustum(z0: float, z1: float, r0: float, r1: float, material: str, label: int,
            n: int = 40, closed_bottom: bool = True, center=(0.0, 0.0)) -> MeshPart:
    """Open-top truncated cone (a pot wall), optionally with a bottom disk."""
    phi = np.linspace(0, 2 * np.pi, n + 1)
    zs = np.linspace(z0, z1, 4)
    rs = np.linspace(r0, r1, 4)
    V = np.stack([center[0] + rs[:, None] * np.cos(phi), center[1] + rs[:, None] * np.sin(phi),
                  np.repeat(zs[:, None], n + 1, 1)], -1).reshape(-1, 3)
    tex = np.stack([np.tile(phi * r1, 4), np.repeat(zs - z0, n + 1)], 1)
    tris = grid_triangles(n + 1, 4)
    part = MeshPart(material, label, V, tris, tex.astype(np.float32), np.zeros(len(tris), np.float32))
    if closed_bottom:
        part = merge([part, disk(z0, r0, material, label, n, center)])
    return part


def disk(z: float, r: float, material: str, label: int, n: int = 40, center=(0.0, 0.0)) -> MeshPart:
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = np.array([0.0, 0.5, 1.0]) * r
    V = [np.array([[center[0], center[1], z]])]
    for q in rr[1:]:
        V.append(np.stack([center[0] + q * np.cos(phi), center[1] + q * np.sin(phi), np.full(n, z)], 1))
    V = np.concatenate(V)
    i = np.arange(n)
    tris = [np.stack([np.zeros(n, int), 1 + i, 1 + (i + 1) % n], 1)]
    a, b = 1 + i, 1 + (i + 1) % n
    tris.append(np.stack([a, a + n, b + n], 1))
    tris.append(np.stack([a, b + n, b], 1))
    tris = np.concatenate(tris).astype(np.int32)
    return MeshPart(material, label, V, tris, V[:, :2].astype(np.float32), np.zeros(len(tris), np.float32))


def quad(corner, eu, ev, nu: int, nv: int, material: str, label: int,
         offset_fn=None, normal=None) -> MeshPart:
    """A rectangle ``corner + a*eu + b*ev`` sampled on an nu x nv grid, optionally displaced."""
    a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
    eu, ev = np.asarray(eu, float), np.asarray(ev, float)
    V = np.asarray(corner, float) + a.ravel()[:, None] * eu + b.ravel()[:, None] * ev
    if offset_fn is not None:
        V = V + offset_fn(a.ravel(), b.ravel())[:, None] * np.asarray(normal, float)
    tex = np.stack([a.ravel() * np.linalg.norm(eu), b.ravel() * np.linalg.norm(ev)], 1)
    tris = grid_triangles(nu, nv)
    return MeshPart(material, label, V, tris, tex.astype(np.float32), np.zeros(len(tris), np.float32))


def box(lo, hi, material: str, label: int) -> MeshPart:
    """An axis-aligned box (6 quads)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = hi - lo
    ex, ey, ez = np.array([d[0], 0, 0]), np.array([0, d[1], 0]), np.array([0, 0, d[2]])
    faces = [quad(lo, ex, ey, 2, 2, material, label), quad(lo + ez, ex, ey, 2, 2, material, label),
             quad(lo, ex, ez, 2, 2, material, label), quad(lo + ey, ex, ez, 2, 2, material, label),
             quad(lo, ey, ez, 2, 2, material, label), quad(lo + ex, ey, ez, 2, 2, material, label)]
    return merge(faces)


def sample_triangles(tri: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniformly on triangles ``tri`` (T, 3, 3), area weighted, and the triangle each
    came from: ground truth for the Chamfer figures, so its density must not follow the mesh's."""
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = rng.choice(len(tri), size=n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[idx]
    return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0]), idx
