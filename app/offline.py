"""The offline pipeline of ``stembot map build``: poses (ground truth, a trajectory file or an
offline SLAM run with a preset chosen from the depth), then labels (a label folder, the source's
own labels or a segmenter backend), then the mapper, fed frame by frame.

Each stage is its service's own core (``services.slam.backend``, ``services.semantics.segmenter``,
``services.semantics.mapper.offline``), never a second implementation; this module only chains
them and names what it used. ``services/semantics/mapper/cli.py`` parses the arguments into a
``BuildRequest`` and calls ``build``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional

import numpy as np

from common.messages import Frame, Intrinsics, Labels
from common.progress import Progress
from services.semantics.mapper.config import MapperConfig
from services.semantics.mapper.offline import OfflineMapper, build_map

Item = tuple[Frame, Optional[np.ndarray], Optional[Labels]]


@dataclass(frozen=True)
class BuildRequest:
    """What to fuse: a data-set folder or recording (``source``), else a simulated climb of ``plant``."""

    source: Optional[str] = None
    """``tum:DIR`` or ``mcap:FILE`` (docs/datasets.md); None: a simulated climb."""
    plant: str = "dracaena"
    seed: int = 0
    frames: int = 60
    """Frames of the simulated climb."""
    width: int = 424
    height: int = 240
    noise: bool = True
    """The simulated camera's D405 noise model (off: exact depth)."""
    intrinsics: Optional[Intrinsics] = None
    """A folder's intrinsics (without or overriding intrinsics.json)."""
    depth_scale: Optional[float] = None
    poses: Optional[str] = None
    """A TUM trajectory file; with ``slam`` None and no file, the source's ground truth."""
    slam: Optional[str] = None
    """Estimate the poses with this SLAM backend first."""
    slam_preset: Optional[str] = None
    """SLAM preset; None: chosen from the data (``services.slam.presets``)."""
    labels: Optional[str] = None
    """A folder of label PNGs; with ``segmenter`` None and no folder, the source's own labels/."""
    segmenter: Optional[str] = None
    segmenter_set: tuple[str, ...] = ()
    max_dt_ms: float = 20.0
    """Pose <-> frame time association window."""
    every: int = 1
    limit: Optional[int] = None


@dataclass
class OfflineBuild:
    """The fused map and a line saying where its frames, poses and labels came from."""

    mapper: OfflineMapper
    what: str
    notes: list[str] = field(default_factory=list)
    """Lines printed while building (the SLAM preset chosen)."""


def build(req: BuildRequest, cfg: MapperConfig, progress: bool = True,
          say: Callable[[str], None] = lambda line: print(line, flush=True)) -> OfflineBuild:
    """Runs the pipeline; ``progress``: counter lines on stderr (``common.progress``); ``say``
    receives the lines worth printing as they come (the SLAM preset chosen)."""
    notes: list[str] = []

    def note(line: str) -> None:
        notes.append(line)
        say(line)

    items, total, what = source_items(req, progress, note) if req.source else plant_items(req)
    counter = Progress("fused", total) if progress else None
    om = build_map(items, cfg, counter.step if counter is not None else None)
    if counter is not None:
        counter.done()
    return OfflineBuild(om, what, notes)


def plant_items(req: BuildRequest) -> tuple[Iterator[Item], int, str]:
    """A simulated climb's frames with its ground-truth poses and labels."""
    from common.datasets import labels_from_ids
    from sim.sequence import climb_sequence

    every = max(1, req.every)

    def items() -> Iterator[Item]:
        n = 0
        for f in climb_sequence(req.plant, n_frames=req.frames, width=req.width, height=req.height,
                                seed=req.seed, noise=req.noise):
            if f.seq % every or (req.limit is not None and n >= req.limit):
                continue
            n += 1
            frame = Frame(seq=f.seq, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics, depth_scale=f.depth_scale,
                          depth=f.depth, rgb=f.rgb, source="sim")
            yield frame, f.T_world_camera, labels_from_ids(f.seq, f.stamp_ns, f.labels, backend="sim")

    total = -(-req.frames // every)
    return items(), (min(total, req.limit) if req.limit is not None else total), \
        f"simulated climb of {req.plant} (ground-truth poses and labels)"


def source_items(req: BuildRequest, progress: bool = False,
                 say: Callable[[str], None] = print) -> tuple[Iterator[Item], int, str]:
    """A folder's or recording's frames with their poses and labels (see ``BuildRequest``)."""
    from common.datasets import DatasetError, LabelFolder, PoseMatcher, labels_from_ids, read_trajectory
    from common.datasets.source import open_source

    source = open_source(req.source, req.intrinsics, req.depth_scale)
    every = max(1, req.every)
    total = -(-len(source) // every)
    if req.limit is not None:
        total = min(total, req.limit)
    max_dt = req.max_dt_ms / 1e3

    label_folder, segmenter = None, None
    if req.labels:
        label_folder = LabelFolder(req.labels)
        if source.folder is not None:
            label_folder.check(source.folder.names[::every][:total])
        label_what = f"labels from {label_folder.path}"
    elif req.segmenter:
        segmenter = make_segmenter(req.segmenter, list(req.segmenter_set))
        label_what = f"labels by the {segmenter.name} segmenter"
    elif source.has_labels:
        label_what = "the folder's labels/"
    else:
        raise DatasetError(f"{req.source} has no labels/ folder: pass --labels DIR (e.g. stembot segment's "
                           "OUT/labels) or --segmenter NAME")

    by_seq = None
    traj = None
    if req.slam:
        by_seq = slam_poses(source, req, every, total, progress, say)
        pose_what = f"poses by SLAM ({req.slam})"
    elif req.poses:
        traj = read_trajectory(req.poses)
        pose_what = f"poses from {req.poses}"
    elif source.ground_truth:
        traj = source.ground_truth
        pose_what = "ground-truth poses"
    else:
        raise DatasetError(f"{req.source} has no ground-truth trajectory: pass --poses TRAJ.txt (TUM format, "
                           "e.g. from stembot slam run) or --slam BACKEND")

    find = PoseMatcher(traj, max_dt) if traj is not None else None

    def items() -> Iterator[Item]:
        from services.semantics.segmenter.offline import label_frame

        own_labels = label_folder is None and segmenter is None
        for name, frame, ids in source.items(with_rgb=segmenter is not None, every=every, limit=req.limit,
                                             with_labels=own_labels):
            T = by_seq.get(frame.seq) if by_seq is not None else find(frame.stamp_ns)  # type: ignore[misc]
            if T is None:
                labels = None
            elif label_folder is not None:
                labels = label_folder.labels(frame, name)
            elif segmenter is not None:
                labels = label_frame(segmenter, frame)
            else:
                labels = labels_from_ids(frame.seq, frame.stamp_ns, ids)
            yield frame, T, labels

    return items(), total, f"{req.source}: {pose_what}, {label_what}"


def make_segmenter(name: str, sets: list[str] | None):
    """A segmenter backend by name with ``KEY=VALUE`` settings, resolved as the service resolves them."""
    from common.config import load_config, parse_sets
    from services.semantics.segmenter.config import SegmenterBackendConfig
    from services.semantics.segmenter.registry import make_segmenter as make

    overrides = parse_sets(sets)
    overrides["backend"] = name
    return make(load_config(SegmenterBackendConfig, overrides=overrides))


def slam_poses(source, req: BuildRequest, every: int, total: int, progress: bool = False,
               say: Callable[[str], None] = print) -> dict[int, np.ndarray]:
    """Runs a SLAM backend over the frames (all of them up to the last one fused); ``seq -> T``
    of every tracked frame, after the backend's loop closures. With ground truth, the SLAM world
    is anchored at the first frame's ground-truth pose, so the map compares with the truth."""
    from common.datasets import match_poses
    from services.slam.backend import make_backend
    from services.slam.config import resolve_config
    from services.slam.presets import choose_for_frames  # the one rule, as stembot slam run

    n_slam = min(len(source), total * every)
    frames = source.items(with_rgb=False, limit=n_slam, with_labels=False)
    _, first, _ = next(iter(source.items(with_rgb=False, limit=1, with_labels=False)))
    choice = choose_for_frames((f for _, f, _ in source.items(with_rgb=False, with_labels=False)),
                               source.folder.depth_range_m if source.folder is not None else None,
                               req.slam_preset)
    say(choice.message())
    preset = choice.name
    cfg = resolve_config(preset, overrides={"backend": req.slam})
    if source.ground_truth:
        T0 = match_poses([first.stamp_ns], source.ground_truth, req.max_dt_ms / 1e3)[0]
        if T0 is not None:
            cfg = dataclasses.replace(cfg, initial_pose=tuple(float(v) for v in T0.ravel()))
    backend = make_backend(cfg)
    counter = Progress(f"SLAM ({backend.name}, {preset})", n_slam) if progress else None
    for _, frame, _ in frames:
        backend.process(frame)
        backend.trajectory_updates()  # offline: the final trajectory holds every correction
        if counter is not None:
            counter.step()
    if counter is not None:
        counter.done()
    return {int(seq): np.asarray(T, np.float64) for seq, _, T in backend.trajectory()}


def write(result: OfflineBuild, out: str, ply: Optional[str] = None) -> list[str]:
    """Saves the snapshot (``.msgpack`` or ``.npz``) and, with ``ply``, the occupied voxels; the
    summary lines (frames fused, voxels, files written)."""
    from services.semantics.mapper.evaluate import GT_LABEL, occupied_voxels
    from services.semantics.mapper.files import save_snapshot, write_ply

    om = result.mapper
    snap = om.snapshot()
    save_snapshot(out, snap)
    st = om.mapper.tree.stats()
    lines = [f"{result.what}; {om.stats.fused} of {om.stats.frames} frames fused"
             + (f" ({om.stats.no_pose} without a pose)" if om.stats.no_pose else "")
             + (f" ({om.stats.mismatched} with labels of another size)" if om.stats.mismatched else ""),
             f"wrote {out}: {st.known_voxels} voxels ({st.occupied_voxels} occupied), "
             f"{st.memory_bytes / 1e6:.1f} MB in the tree"]
    if ply:
        pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
        write_ply(ply, pts, np.array([GT_LABEL.get(x, 3) for x in names], np.int32))
        lines.append(f"wrote {len(pts)} voxel centroids to {ply}")
    return lines
