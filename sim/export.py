"""File output: ground-truth PLY and TUM RGB-D folders (trajectories: ``common.datasets.trajectory``).

TUM RGB-D layout (as the public benchmark): ``rgb/<t>.png``, ``depth/<t>.png`` (16-bit, by
default 5000 units per metre, the TUM convention, so stock TUM readers work), ``rgb.txt``,
``depth.txt``, ``groundtruth.txt`` (``t tx ty tz qx qy qz qw``, camera in world, seconds), plus
``intrinsics.json`` (fx fy cx cy width height depth_scale) and ``labels/<t>.png`` (0 none,
1 traversable, 2 obstacle, 3 other) named like the depth images: the project's data-set folder
format, written by ``common.datasets.FolderWriter`` (``docs/datasets.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .plant import Plant
from .skeleton import Skeleton

LABEL_COLORS = np.array([[0, 0, 0], [40, 200, 40], [220, 40, 40], [128, 128, 128]], np.uint8)


def write_ply_points(path, points: np.ndarray, labels: np.ndarray | None = None,
                     colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY: x y z float32 [, red green blue uchar] [, label uchar]."""
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if labels is not None and colors is None:
        colors = LABEL_COLORS[np.clip(np.asarray(labels, int), 0, 3)]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        fields += [("label", "u1")]
    arr = np.empty(len(pts), dtype=fields)
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        c = np.asarray(colors, np.uint8)
        arr["red"], arr["green"], arr["blue"] = c[:, 0], c[:, 1], c[:, 2]
    if labels is not None:
        arr["label"] = np.asarray(labels, np.uint8)
    kind = {"<f4": "float", "u1": "uchar", "<i4": "int"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}"]
    header += [f"property {kind[t]} {n}" for n, t in fields] + ["end_header", ""]
    with open(path, "wb") as f:
        f.write("\n".join(header).encode("ascii"))
        f.write(arr.tobytes())


def write_skeleton_ply(path, skeleton: Skeleton) -> None:
    """Skeleton as PLY: vertices (x y z radius segment) and edges (vertex1 vertex2), junction
    edges joining each child's base to its parent's nearest node."""
    verts, edges, first = [], [], {}
    for seg in skeleton.segments:
        base = sum(len(v) for v in verts)
        first[seg.id] = base
        v = np.zeros(len(seg.points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                             ("radius", "<f4"), ("segment", "<i4")])
        v["x"], v["y"], v["z"] = seg.points.T
        v["radius"], v["segment"] = seg.radii, seg.id
        verts.append(v)
        edges += [(base + i, base + i + 1) for i in range(len(seg.points) - 1)]
        if seg.parent >= 0:
            par = skeleton[seg.parent]
            k = int(np.argmin(np.abs(par.s - seg.parent_s)))
            edges.append((first[seg.parent] + k, base))
    V = np.concatenate(verts)
    E = np.array(edges, dtype=[("vertex1", "<i4"), ("vertex2", "<i4")])
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(V)}",
              "property float x", "property float y", "property float z", "property float radius",
              "property int segment", f"element edge {len(E)}", "property int vertex1",
              "property int vertex2", "end_header", ""]
    with open(path, "wb") as f:
        f.write("\n".join(header).encode("ascii"))
        f.write(V.tobytes())
        f.write(E.tobytes())


def export_ground_truth(plant: Plant, out_dir, n_points: int = 200_000, seed: int = 0) -> dict:
    """Write ``cloud.ply`` (labelled surface samples) and ``skeleton.ply``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pts, lab = plant.sample_surface(n_points, seed)
    paths = {"cloud": out / "cloud.ply"}
    write_ply_points(paths["cloud"], pts, lab)
    if plant.skeleton is not None:
        paths["skeleton"] = out / "skeleton.ply"
        write_skeleton_ply(paths["skeleton"], plant.skeleton)
    return paths


def write_tum_rgbd(out_dir, frames: Iterable, depth_scale: float = 5000.0,
                   progress: Callable[[], None] | None = None,
                   depth_range_m: tuple[float, float] | None = None) -> int:
    """Write frames (``SimFrame``-like: stamp_ns, rgb, depth, depth_scale, labels,
    T_world_camera, intrinsics) as a data-set folder in the project's one format
    (``common.datasets``, ``docs/datasets.md``): exactly what ``stembot segment`` and
    ``stembot map build --source tum:DIR`` read. ``depth_range_m`` (the camera's valid depth)
    goes into ``intrinsics.json``, so a reader can pick its settings from the data. Returns the
    number of frames."""
    import json

    from common.datasets import FolderWriter

    writer = FolderWriter(out_dir, depth_scale)
    (writer.root / "labels").mkdir(parents=True, exist_ok=True)
    for fr in frames:
        writer.add(fr.stamp_ns, fr.depth, fr.depth_scale, fr.intrinsics, rgb=fr.rgb, labels=fr.labels,
                   T_world_camera=fr.T_world_camera)
        if progress is not None:
            progress()
    n = writer.close()
    info = writer.root / "intrinsics.json"
    if depth_range_m is not None and info.is_file():
        d = json.loads(info.read_text())
        d["depth_range_m"] = [round(float(depth_range_m[0]), 4), round(float(depth_range_m[1]), 4)]
        info.write_text(json.dumps(d, indent=2) + "\n")
    return n
