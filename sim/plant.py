"""The ``Plant``: skeleton, labelled meshes and ground truth of one simulated specimen."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.labels import LABEL_NAMES, LABEL_NONE, LABEL_OBSTACLE, LABEL_OTHER, LABEL_TRAVERSABLE  # noqa: F401

from .meshing import MeshPart, sample_triangles
from .skeleton import Protrusion, Skeleton

# the simulator's names for the label ids of common.labels: a stem is traversable, a leaf an obstacle
LABEL_STEM, LABEL_LEAF = LABEL_TRAVERSABLE, LABEL_OBSTACLE


@dataclass
class Plant:
    """One specimen. World frame: metres, z up, pot top centre (plant base) at the origin.

    ``parts`` hold the geometry per material; each part has one ground-truth label.
    ``height_m`` is the specimen's overall height from the bottom of its pot (or bench base)
    to its highest point, the way the paper measured its plants.
    """

    name: str
    seed: int
    skeleton: Skeleton | None
    parts: list[MeshPart]
    protrusions: list[Protrusion] = field(default_factory=list)
    leaf_count: int = 0
    base_z: float = 0.0  # bottom of the pot or bench base
    meta: dict = field(default_factory=dict)
    pests: object = None  # a sim.pests.PestSet (issue 25); its meshes are not in ``parts``

    @property
    def height_m(self) -> float:
        top = max(float(p.vertices[:, 2].max()) for p in self.parts)
        return top - self.base_z

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.concatenate([p.vertices for p in self.parts])
        return v.min(0), v.max(0)

    def n_triangles(self) -> int:
        return sum(p.n_triangles for p in self.parts)

    def parts_with_label(self, label: int) -> list[MeshPart]:
        return [p for p in self.parts if p.label == label]

    @property
    def meshes(self) -> dict:
        """Open3D legacy ``TriangleMesh`` per label id (1 stem, 2 leaf, 3 other)."""
        import open3d as o3d

        out = {}
        for label in sorted({p.label for p in self.parts}):
            ps = self.parts_with_label(label)
            offs = np.cumsum([0] + [len(p.vertices) for p in ps[:-1]])
            m = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(np.concatenate([p.vertices for p in ps])),
                o3d.utility.Vector3iVector(np.concatenate([p.triangles + o for p, o in zip(ps, offs)])))
            m.compute_vertex_normals()
            out[label] = m
        return out

    def sample_surface(self, n: int, seed: int = 0,
                       labels: tuple[int, ...] = (LABEL_TRAVERSABLE, LABEL_OBSTACLE, LABEL_OTHER)):
        """Area-uniform ground-truth surface samples: ``(points (n,3) float64, labels (n,) uint8)``."""
        rng = np.random.default_rng(seed)
        tris, labs = [], []
        for p in self.parts:
            if p.label in labels:
                tris.append(p.vertices[p.triangles])
                labs.append(np.full(len(p.triangles), p.label, np.uint8))
        if not tris:
            return np.zeros((0, 3)), np.zeros(0, np.uint8)
        tri = np.concatenate(tris)
        lab = np.concatenate(labs)
        pts, idx = sample_triangles(tri, n, rng)
        return pts, lab[idx]

    def stats(self) -> dict:
        """Figures for ``stembot sim info``: height, stem diameters, junction angles, leaves."""
        out = {"name": self.name, "seed": self.seed, "height_m": round(self.height_m, 4),
               "leaf_count": self.leaf_count, "triangles": self.n_triangles(),
               "protrusions": len(self.protrusions)}
        if self.skeleton is not None:
            d = self.skeleton.diameters()
            js = self.skeleton.junctions()
            out.update({
                "segments": len(self.skeleton),
                "stem_length_m": round(self.skeleton.total_length(), 4),
                "stem_diameter_mm_min": round(float(d.min()) * 1000, 2),
                "stem_diameter_mm_max": round(float(d.max()) * 1000, 2),
                "junction_angles_deg": [round(float(np.degrees(j.angle)), 1) for j in js],
                "min_curvature_radius_mm": round(float(min(np.min(s.curvature_radius()) for s in self.skeleton.segments)) * 1000, 1)
                if any(np.isfinite(s.curvature_radius()).any() for s in self.skeleton.segments) else None,
            })
        if self.pests is not None:
            out["pests"] = self.pests.summary()
        return out
