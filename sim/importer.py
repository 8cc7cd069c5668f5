"""Plants from a user's meshes (PLY, OBJ, GLB/GLTF), e.g. a lab's photogrammetry scan.

Either a stem mesh and a leaf mesh (and optionally an ``other_mesh`` for pot or stake), or one
mesh with per-face labels: a ``face_labels`` array, a PLY face property ``label``/``class``, or a
GLB/OBJ whose parts are named ``stem``/``trunk``/``branch`` and ``leaf``/``petiole``. Labels are
the project's ids (1 traversable, 2 obstacle, 3 other; faces labelled 0 are dropped).

The robot needs a skeleton: pass one, or let ``estimate_skeleton`` fit a single stem axis from
horizontal slices of the stem mesh (one trunk only; branched scans need a given skeleton).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import MeshImportError
from .meshing import MeshPart
from .plant import LABEL_LEAF, LABEL_OTHER, LABEL_STEM, Plant
from .skeleton import Segment, Skeleton

SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".stl", ".off")
_MATERIAL = {LABEL_STEM: "bark_olea", LABEL_LEAF: "leaf_ficus", LABEL_OTHER: "pot_grey"}
_NAME_LABELS = [(("stem", "trunk", "branch", "stalk"), LABEL_STEM),
                (("leaf", "leaves", "petiole", "foliage"), LABEL_LEAF)]


def _read(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(vertices, faces, per-face labels or None) of a mesh file."""
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise MeshImportError(f"mesh file not found: {p}")
    if p.suffix.lower() not in SUFFIXES:
        raise MeshImportError(f"{p.name}: unsupported mesh format {p.suffix!r}; use one of {', '.join(SUFFIXES)}")
    try:
        obj = trimesh.load(str(p), process=False)
    except Exception as e:  # trimesh raises many types on bad files
        raise MeshImportError(f"cannot read mesh {p}: {type(e).__name__}: {e}") from None
    if isinstance(obj, trimesh.Scene):
        vs, fs, ls, off = [], [], [], 0
        named = False
        for name, g in obj.geometry.items():
            if not hasattr(g, "faces") or len(g.faces) == 0:
                continue
            # Bake the scene graph transform of every instance of this geometry.
            nodes = obj.graph.geometry_nodes.get(name, [None])
            for node in nodes:
                T = obj.graph[node][0] if node is not None else np.eye(4)
                v = np.asarray(g.vertices, float) @ T[:3, :3].T + T[:3, 3]
                vs.append(v)
                fs.append(np.asarray(g.faces) + off)
                off += len(v)
                lab = _label_from_name(f"{name} {node or ''}")
                named |= lab is not None
                ls.append(np.full(len(g.faces), lab if lab is not None else LABEL_OTHER, np.uint8))
        if not fs:
            raise MeshImportError(f"mesh {p} is empty (no triangles)")
        return np.concatenate(vs), np.concatenate(fs), (np.concatenate(ls) if named else None)
    if not hasattr(obj, "faces") or obj.faces is None or len(obj.faces) == 0:
        raise MeshImportError(f"mesh {p} is empty (no triangles)")
    labels = None
    raw = obj.metadata.get("_ply_raw", {}) if isinstance(obj.metadata, dict) else {}
    face = raw.get("face", {}).get("data", {}) if isinstance(raw, dict) else {}
    names = face.dtype.names or () if hasattr(face, "dtype") else tuple(face.keys()) if isinstance(face, dict) else ()
    for key in ("label", "class", "semantic", "labels"):
        if key in names:
            labels = np.asarray(face[key]).reshape(-1).astype(np.int64)
            break
    return np.asarray(obj.vertices, float), np.asarray(obj.faces, np.int64), labels


def _label_from_name(name: str) -> int | None:
    n = name.lower()
    for words, lab in _NAME_LABELS:
        if any(w in n for w in words):
            return lab
    return None


def _part(v: np.ndarray, f: np.ndarray, label: int) -> MeshPart:
    used = np.unique(f)
    remap = np.full(len(v), -1, np.int64)
    remap[used] = np.arange(len(used))
    vv = v[used]
    tex = np.stack([vv[:, 0] + vv[:, 1], vv[:, 2]], 1).astype(np.float32)  # planar, metres
    return MeshPart(_MATERIAL[label], label, vv, remap[f].astype(np.int32), tex,
                    np.zeros(len(f), np.float32))


def estimate_skeleton(stem: MeshPart, slice_m: float = 0.01) -> Skeleton | None:
    """A single vertical stem axis from horizontal slices of the stem vertices (None if too few)."""
    tri = stem.vertices[stem.triangles]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        return None
    rng = np.random.default_rng(0)
    idx = rng.choice(len(tri), 20000, p=area / area.sum())
    a, b = rng.random((2, 20000))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[idx]
    v = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    z0, z1 = v[:, 2].min(), v[:, 2].max()
    if z1 - z0 < 3 * slice_m:
        return None
    pts, rad = [], []
    for z in np.arange(z0, z1, slice_m):
        sel = v[(v[:, 2] >= z) & (v[:, 2] < z + slice_m)]
        if len(sel) < 6:
            continue
        c = sel[:, :2].mean(0)
        pts.append([c[0], c[1], z + slice_m / 2])
        rad.append(np.percentile(np.linalg.norm(sel[:, :2] - c, axis=1), 90))  # caps pull a median in
    if len(pts) < 3:
        return None
    P, r = np.array(pts), np.array(rad)
    k = min(5, len(P))  # moving average against slice noise
    ker = np.ones(k) / k
    pad = k // 2
    for i in range(2):
        q = np.pad(P[:, i], pad, mode="edge")
        P[:, i] = np.convolve(q, ker, "valid")[: len(P)]
    r = np.convolve(np.pad(r, pad, mode="edge"), ker, "valid")[: len(r)]
    return Skeleton([Segment(0, -1, P, np.maximum(r, 1e-3))])


def load_plant(stem_mesh=None, leaf_mesh=None, mesh=None, face_labels=None, other_mesh=None,
               name: str = "imported", scale: float = 1.0, recenter: bool = True,
               skeleton: Skeleton | None = None, estimate: bool = True) -> Plant:
    """Build a Plant from mesh files; raises ``MeshImportError`` with the reason on bad input."""
    if mesh is None and stem_mesh is None and leaf_mesh is None:
        raise MeshImportError("give stem_mesh and leaf_mesh, or one labelled mesh")
    if mesh is not None and (stem_mesh is not None or leaf_mesh is not None):
        raise MeshImportError("give either one labelled mesh or separate stem/leaf meshes, not both")
    if not (np.isfinite(scale) and scale > 0):
        raise MeshImportError("scale must be a positive number")
    groups: list[tuple[np.ndarray, np.ndarray, int]] = []
    if mesh is not None:
        v, f, lab = _read(mesh)
        if face_labels is not None:
            lab = np.asarray(face_labels).reshape(-1)
        if lab is None:
            raise MeshImportError(
                f"mesh {mesh} is unlabelled: pass face_labels, a PLY face property 'label', "
                "or name its parts stem/leaf, or give separate stem_mesh and leaf_mesh")
        if len(lab) != len(f):
            raise MeshImportError(f"{len(lab)} face labels for {len(f)} faces in {mesh}")
        bad = set(np.unique(lab).tolist()) - {0, 1, 2, 3}
        if bad:
            raise MeshImportError(f"face labels must be 0..3 (0 none, 1 stem, 2 leaf, 3 other); got {sorted(bad)}")
        for label in (LABEL_STEM, LABEL_LEAF, LABEL_OTHER):
            sel = lab == label
            if sel.any():
                groups.append((v, f[sel], label))
        if not any(g[2] in (LABEL_STEM, LABEL_LEAF) for g in groups):
            raise MeshImportError(f"mesh {mesh} has no stem (1) or leaf (2) faces")
    else:
        for path, label in ((stem_mesh, LABEL_STEM), (leaf_mesh, LABEL_LEAF), (other_mesh, LABEL_OTHER)):
            if path is not None:
                v, f, _ = _read(path)
                groups.append((v, f, label))
    parts = [_part(v * scale, f, label) for v, f, label in groups]
    stems = [p for p in parts if p.label == LABEL_STEM]
    if recenter:
        ref = stems[0].vertices if stems else np.concatenate([p.vertices for p in parts])
        zmin = ref[:, 2].min()
        base = ref[ref[:, 2] < zmin + 0.01]
        shift = np.array([base[:, 0].mean(), base[:, 1].mean(), zmin])
        for p in parts:
            p.vertices = p.vertices - shift
    if skeleton is None and estimate and stems:
        skeleton = estimate_skeleton(stems[0])
    base_z = min(float(p.vertices[:, 2].min()) for p in parts)
    return Plant(name, 0, skeleton, parts, [], 0, base_z, {"imported": True})
