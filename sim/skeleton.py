"""The stem skeleton: centre-line polylines with radii, their parents and junctions.

A ``Segment`` is one stem piece from its base (on the parent's axis, or the pot for the root) to
its tip. Its frames are rotation-minimising; a child's first normal is the parent's normal at the
junction carried over by the smallest rotation from the parent's tangent to the child's. That
makes the robot's ``angle`` around the stem continuous through a branch transition.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import PlantError
from .frames import polyline_frames, rotation_between


@dataclass
class Protrusion:
    """A knot or bump on a stem: the robot stalls on one higher than its torque allows."""

    segment: int
    s: float  # arc length along the segment (m)
    angle: float  # around the axis, same convention as the robot's angle (rad)
    height: float  # radial height above the stem surface (m)
    width: float = 0.004  # Gaussian sigma along the surface (m)


@dataclass
class Segment:
    id: int
    parent: int  # -1 for a root
    points: np.ndarray  # (N, 3) centre line, base first
    radii: np.ndarray  # (N,) metres
    parent_s: float = 0.0  # arc length on the parent where this segment starts
    s: np.ndarray = field(init=False, repr=False)
    T: np.ndarray = field(init=False, repr=False)
    N: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.radii = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        if len(self.points) < 2 or len(self.radii) != len(self.points):
            raise PlantError(f"segment {self.id}: need >= 2 points and one radius per point")
        if np.any(self.radii <= 0):
            raise PlantError(f"segment {self.id}: radii must be positive")
        self.set_first_normal(None)

    def set_first_normal(self, n0: np.ndarray | None) -> None:
        self.s, self.T, self.N, self.B = polyline_frames(self.points, n0)
        self._s_list = self.s.tolist()
        self._r_list = self.radii.tolist()

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def frame_at(self, s: float):
        """Axis point, tangent, normal, binormal and radius at arc length ``s`` (clamped).

        Scalar code on purpose: the robot calls this several times per 90 Hz step."""
        L = self._s_list
        s = min(max(float(s), 0.0), L[-1])
        i = min(max(bisect.bisect_left(L, s) - 1, 0), len(L) - 2)
        ds = L[i + 1] - L[i]
        w = 0.0 if ds <= 0 else (s - L[i]) / ds
        P, T, N = self.points, self.T, self.N
        p = P[i] + (P[i + 1] - P[i]) * w
        t = T[i] + (T[i + 1] - T[i]) * w
        t = t / math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
        n = N[i] + (N[i + 1] - N[i]) * w
        n = n - (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]) * t
        n = n / math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        b = np.array([t[1] * n[2] - t[2] * n[1], t[2] * n[0] - t[0] * n[2], t[0] * n[1] - t[1] * n[0]])
        r = self._r_list[i] * (1 - w) + self._r_list[i + 1] * w
        return p, t, n, b, r

    def radial(self, s: float, angle: float):
        """Outward surface normal at (s, angle), the axis point and the radius."""
        p, t, n, b, r = self.frame_at(s)
        e = np.cos(angle) * n + np.sin(angle) * b
        return e, p, t, r

    def closest(self, q: np.ndarray):
        """Arc length of the closest axis point to ``q`` and the distance to the axis."""
        a = self.points[:-1]
        d = self.points[1:] - a
        L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
        w = np.clip(np.einsum("ij,ij->i", q - a, d) / L2, 0, 1)
        c = a + d * w[:, None]
        dist = np.linalg.norm(q - c, axis=1)
        i = int(np.argmin(dist))
        return float(self.s[i] + w[i] * (self.s[i + 1] - self.s[i])), float(dist[i])

    def curvature_radius(self) -> np.ndarray:
        """Radius of curvature at interior points (inf on straight parts), from the turning rate."""
        dT = np.linalg.norm(np.diff(self.T, axis=0), axis=1)
        ds = np.diff(self.s)
        k = np.where(ds > 0, 2 * np.arcsin(np.clip(dT / 2, 0, 1)) / np.maximum(ds, 1e-12), 0)
        with np.errstate(divide="ignore"):
            return np.where(k > 1e-6, 1.0 / k, np.inf)


@dataclass
class Junction:
    parent: int
    child: int
    s: float  # on the parent
    angle: float  # between the parent tangent and the child's first tangent (rad)
    point: np.ndarray  # the child's base on the parent axis
    direction: np.ndarray  # the child's first tangent
    parent_ends: bool  # True when the parent stops here (a fork or an elbow)
    parent_tangent: np.ndarray = None  # the parent's tangent at the junction
    parent_radius: float = 0.0
    child_radius: float = 0.0


class Skeleton:
    """Segments in parent-before-child order, with junction lookup."""

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise PlantError("a skeleton needs at least one segment")
        self.segments = list(segments)
        ids = [s.id for s in self.segments]
        if ids != list(range(len(ids))):
            raise PlantError("segment ids must be 0..n-1 in order")
        self._children: dict[int, list[int]] = {i: [] for i in ids}
        for seg in self.segments:
            if seg.parent >= seg.id:
                raise PlantError(f"segment {seg.id}: parent must come first")
            if seg.parent >= 0:
                self._children[seg.parent].append(seg.id)
                par = self.segments[seg.parent]
                _, t, n, _, _ = par.frame_at(seg.parent_s)
                R = rotation_between(t, seg.T[0])
                seg.set_first_normal(R @ n)
        self._build_junctions()

    def __len__(self) -> int:
        return len(self.segments)

    def __getitem__(self, i: int) -> Segment:
        return self.segments[i]

    def children(self, i: int) -> list[int]:
        return list(self._children[i])

    def roots(self) -> list[int]:
        return [s.id for s in self.segments if s.parent < 0]

    def _build_junctions(self) -> None:
        out = []
        for seg in self.segments:
            if seg.parent < 0:
                continue
            par = self.segments[seg.parent]
            _, t, _, _, r = par.frame_at(seg.parent_s)
            ang = float(np.arccos(np.clip(np.dot(t, seg.T[0]), -1, 1)))
            ends = seg.parent_s >= par.length - 1e-6
            out.append(Junction(par.id, seg.id, float(seg.parent_s), ang, seg.points[0].copy(),
                                seg.T[0].copy(), ends, t, float(r), float(seg.radii[0])))
        self._junctions = out
        self._on = {i: [j for j in out if j.parent == i] for i in range(len(self.segments))}
        self._up = {j.child: j for j in out}

    def junctions(self) -> list[Junction]:
        return list(self._junctions)

    def junctions_on(self, i: int) -> list[Junction]:
        return self._on[i]

    def parent_junction(self, i: int) -> Junction | None:
        """The junction where segment ``i`` starts (None for a root)."""
        return self._up.get(i)

    def diameters(self) -> np.ndarray:
        return np.concatenate([2 * s.radii for s in self.segments])

    def total_length(self) -> float:
        return float(sum(s.length for s in self.segments))

    def closest(self, q: np.ndarray):
        """(segment id, s, distance to axis) of the axis point closest to ``q``."""
        best = (-1, 0.0, np.inf)
        for seg in self.segments:
            s, d = seg.closest(np.asarray(q, float))
            if d < best[2]:
                best = (seg.id, s, d)
        return best

    def surface_distance(self, q: np.ndarray) -> float:
        """Distance of ``q`` from the union of stem tubes (negative inside), ignoring bumps."""
        best = np.inf
        for seg in self.segments:
            s, d = seg.closest(np.asarray(q, float))
            _, _, _, _, r = seg.frame_at(s)
            if abs(d - r) < abs(best):
                best = d - r
        return float(best)
