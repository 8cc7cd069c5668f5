"""Pure helpers of the viewer: class colours, voxel thinning, plan vectors, growing polylines.

Numpy only; ``scene.py`` calls them, the tests check them with plain arrays.
"""

from __future__ import annotations

import zlib

import numpy as np

# One colour per class name, shared by the segmenter's labels and the map, so the trunk in the
# label overlay and the traversable voxels built from it look alike (the report's colours:
# traversable brown, obstacle green).
NAMED_COLOURS: dict[str, tuple[int, int, int]] = {
    "traversable": (140, 86, 75),
    "obstacle": (44, 160, 44),
    "trunk": (140, 86, 75),
    "leaves": (44, 160, 44),
    "sky": (135, 206, 235),
    "light": (255, 221, 87),
    "wall": (170, 170, 170),
    "curtain": (148, 103, 189),
    "grate": (90, 90, 90),
    "free": (200, 200, 255),
}
# matplotlib's tab10, for names not above: picked by a stable hash of the name (not ``hash()``,
# which differs between processes), so a class keeps its colour from one run to the next
FALLBACK = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                     (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], np.uint8)
NONE_COLOUR = (0, 0, 0, 0)  # pixels without a label: transparent over the image


def class_colour(name: str) -> tuple[int, int, int]:
    """The RGB colour of a class name."""
    if name in NAMED_COLOURS:
        return NAMED_COLOURS[name]
    return tuple(int(c) for c in FALLBACK[zlib.crc32(name.encode()) % len(FALLBACK)])  # type: ignore[return-value]


def class_colours(classes: list[str]) -> np.ndarray:
    """RGB colours (K, 3) uint8 of a class list, in its order."""
    return np.array([class_colour(c) for c in classes], np.uint8).reshape(-1, 3)


def annotation(classes: list[str], none_label: str = "none") -> list[tuple[int, str, tuple[int, ...]]]:
    """(id, label, colour) of each class for a Rerun annotation context: class i gets id i + 1,
    id 0 is ``none_label`` (transparent), as ``label_ids`` and the map's class ids number them."""
    return [(0, none_label, NONE_COLOUR)] + [(i + 1, c, class_colour(c)) for i, c in enumerate(classes)]


def label_ids(index: np.ndarray, no_label: int = 255) -> np.ndarray:
    """Segmenter class indices (255 = none) as annotation ids: class i -> i + 1, none -> 0.
    ``Labels`` holds at most 254 classes, so the ids fit uint8 (half the bytes of uint16)."""
    index = np.asarray(index)
    ids = np.where(index == no_label, 0, index.astype(np.int32) + 1)
    if ids.max(initial=0) > 255:
        raise ValueError("class index beyond 254")
    return ids.astype(np.uint8)


def thin_voxels(keys: np.ndarray, cls: np.ndarray, resolution: float, max_voxels: int
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """At most ``max_voxels`` (centre, class) pairs from occupied voxels.

    ``keys`` are signed voxel indices (N, 3) of cell size ``resolution``, ``cls`` their class
    numbers. Up to ``max_voxels`` they come back as they are (centres at ``(key + 0.5) * res``);
    above it they are merged into cells ``f`` voxels wide, the smallest ``f`` that fits, each cell
    taking the class most of its voxels have (ties to the lower class number). Returns centres
    (M, 3) float64, classes (M,) and the cell size."""
    keys = np.asarray(keys, np.int64).reshape(-1, 3)
    cls = np.asarray(cls).reshape(-1)
    if len(keys) != len(cls):
        raise ValueError(f"{len(keys)} voxel keys for {len(cls)} classes")
    if len(keys) <= max_voxels:
        return (keys + 0.5) * resolution, cls, float(resolution)
    # a surface map shrinks by about f^2 per factor f: start there and grow until it fits
    f = max(2, int(np.ceil(np.sqrt(len(keys) / max_voxels))))
    while True:
        cells = np.floor_divide(keys, f)
        uniq, inverse = np.unique(cells, axis=0, return_inverse=True)
        if len(uniq) <= max_voxels:
            break
        f += max(1, f // 4)
    inverse = inverse.reshape(-1)
    n_cls = int(cls.max()) + 1 if len(cls) else 1
    votes = np.zeros((len(uniq), n_cls), np.int64)
    np.add.at(votes, (inverse, cls.astype(np.int64)), 1)
    return (uniq + 0.5) * (resolution * f), votes.argmax(axis=1).astype(cls.dtype), float(resolution * f)


def plan_arrows(path: np.ndarray, normals: np.ndarray, headings: np.ndarray, length: float, max_arrows: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Origins and the n and b vectors (each (M, 3), ``length`` long) at up to ``max_arrows``
    states spread evenly along a plan, the first and the last included. A zero vector stays zero."""
    path = np.asarray(path, np.float64).reshape(-1, 3)
    n = len(path)
    if np.shape(normals) != (n, 3) or np.shape(headings) != (n, 3):
        raise ValueError(f"plan of {n} states with normals {np.shape(normals)} and headings {np.shape(headings)}")
    if n == 0:
        empty = np.zeros((0, 3))
        return empty, empty, empty
    idx = np.unique(np.round(np.linspace(0, n - 1, min(n, max_arrows))).astype(int))

    def scaled(v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, np.float64)[idx]
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0) * length

    return path[idx], scaled(normals), scaled(headings)


class Polyline:
    """A trajectory that grows one position at a time, thinned: points closer than ``min_step``
    to the last kept one are skipped, and beyond ``max_points`` every other point is dropped
    (the first and the newest stay)."""

    def __init__(self, min_step: float, max_points: int) -> None:
        self.min_step = float(min_step)
        self.max_points = int(max_points)
        self._pts: list[np.ndarray] = []

    def add(self, p: np.ndarray) -> bool:
        """Add a position; True if it was kept."""
        p = np.asarray(p, np.float64).reshape(3)
        if self._pts and np.linalg.norm(p - self._pts[-1]) < self.min_step:
            return False
        self._pts.append(p)
        if len(self._pts) > self.max_points:
            self._pts = self._pts[:-1:2] + [self._pts[-1]]
        return True

    def replace(self, points: np.ndarray) -> None:
        self._pts = [np.asarray(p, np.float64) for p in np.asarray(points).reshape(-1, 3)]
        if len(self._pts) > self.max_points:
            step = int(np.ceil(len(self._pts) / self.max_points))
            self._pts = self._pts[:-1:step] + [self._pts[-1]]

    def __len__(self) -> int:
        return len(self._pts)

    def points(self) -> np.ndarray:
        return np.array(self._pts, np.float64).reshape(-1, 3)
