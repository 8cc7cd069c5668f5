"""Scoring a segmenter on simulated frames: viewpoints, rendering, per-class IoU and rate.

Used by ``bench/segmenter.py``, the tests and ``stembot segmenter eval``. It imports ``sim``
lazily, so the segmenter core and service never depend on the simulator.

Two kinds of viewpoint:

- inspection views (``render_frames``): a random point on a random stem segment (weighted by
  length), a random azimuth around the stem, 6-25 cm from its axis, looking at the axis with the
  stem upright in the image, with a random tilt along the stem. Leaves come between camera and
  stem wherever the plant puts them;
- climbing views (``climb_frames``): the simulated robot's own camera as it climbs
  (``sim.sequence.climb_sequence``), looking up its stem from a few centimetres;
- scenes of a split (``scene_frames``): the climb of one ``sim.splits.SceneSpec`` (crop,
  background, depth-noise profile), so tuning and held-out scenes are never mixed.

Each score pools pixels over its frames twice: all pixels, and only those with valid depth
(the pixels the mapper fuses, so the figure that reaches the map).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from common import d405
from services.semantics.segmenter.base import Segmenter
from services.semantics.segmenter.metrics import IoUAccumulator, valid_depth
from services.semantics.segmenter.vocabulary import to_gt_ids


@dataclass(frozen=True)
class ViewConfig:
    """Where the evaluation camera stands relative to the stem it looks at."""

    #: distance from the stem axis [m]: the D405's best range is 7-50 cm and the robot's camera
    #: looks at its own stem from a few centimetres
    min_distance_m: float = 0.06
    max_distance_m: float = 0.25
    #: tilt of the view along the stem [rad] (the robot looks up or down its stem)
    max_tilt_rad: float = 0.6
    #: the image size: the stack's D405 mode
    width: int = d405.DEFAULT_MODE[0]
    height: int = d405.DEFAULT_MODE[1]


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """T_world_camera of an OpenCV camera (z forward, y down) at ``eye`` looking at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    y = -(up - np.dot(up, z) * z)
    if np.linalg.norm(y) < 1e-6:
        y = np.cross(z, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def viewpoints(plant, n: int, seed: int = 0, config: ViewConfig = ViewConfig()) -> list[np.ndarray]:
    """``n`` camera poses looking at the stems of ``plant`` (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    segs = list(plant.skeleton.segments)
    lengths = np.array([s.length for s in segs])
    out = []
    for _ in range(n):
        seg = segs[rng.choice(len(segs), p=lengths / lengths.sum())]
        s = rng.uniform(0.05, 0.95) * seg.length
        e, p, t, r = seg.radial(s, rng.uniform(0, 2 * np.pi))
        d = rng.uniform(config.min_distance_m, config.max_distance_m) + r
        tilt = rng.uniform(-config.max_tilt_rad, config.max_tilt_rad)
        eye = p + d * (np.cos(tilt) * e - np.sin(tilt) * t)
        out.append(_look_at(eye, p, t))
    return out


@dataclass
class Frame:
    rgb: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray
    intrinsics: object


def render_frames(plant_name: str, seeds: Iterable[int], views_per_seed: int,
                  config: ViewConfig = ViewConfig(), noise: bool = True) -> Iterator[Frame]:
    """Simulated D405 frames of preset ``plant_name``: ``views_per_seed`` views of each seed's plant."""
    from sim.camera import D405Camera
    from sim.plants import make_plant
    from sim.scene import make_scene

    for seed in seeds:
        plant = make_plant(plant_name, seed=seed)
        scene = make_scene(plant, seed=seed)
        cam = D405Camera(config.width, config.height, noise=noise, seed=seed)
        for T in viewpoints(plant, views_per_seed, seed=1000 + seed, config=config):
            r = cam.render(scene, T)
            yield Frame(r.rgb, r.depth_m, r.labels, cam.intrinsics)


def climb_frames(plant_name: str, seeds: Iterable[int], frames_per_seed: int, every: int = 20,
                 width: int = 424, height: int = 240) -> Iterator[Frame]:
    """Frames of the simulated robot's own camera while it climbs (``sim.sequence``): the view
    along its stem, from a few centimetres. Every ``every``-th frame, so views differ."""
    from sim.sequence import climb_sequence

    for seed in seeds:
        for i, f in enumerate(climb_sequence(plant_name, n_frames=frames_per_seed * every, width=width,
                                             height=height, seed=seed)):
            if i % every == 0:
                yield Frame(f.rgb, f.depth_m, f.labels, f.intrinsics)


def scene_frames(spec, n_frames: int = 60, every: int = 15, width: int = 424, height: int = 240) -> Iterator[Frame]:
    """Every ``every``-th frame of the climb of ``spec`` (a ``sim.splits.SceneSpec``)."""
    from sim import splits

    for i, f in enumerate(splits.sequence(spec, n_frames=n_frames, width=width, height=height)):
        if i % every == 0:
            yield Frame(f.rgb, f.depth_m, f.labels, f.intrinsics)


@dataclass
class Score:
    """Per-class IoU over a set of frames, all pixels and valid-depth pixels, and the rate."""

    iou: dict[str, float] = field(default_factory=dict)
    frames: int = 0
    seconds: float = 0.0
    #: the same IoU over the pixels with valid depth only (those that reach the map)
    iou_valid: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


def score(segmenter: Segmenter, frames: Iterable[Frame]) -> Score:
    """IoU (pixels pooled over all frames; all pixels and valid-depth pixels) and frames/s of
    ``segment`` alone (rendering excluded)."""
    acc, acc_valid = IoUAccumulator(), IoUAccumulator()
    n, t = 0, 0.0
    for f in frames:
        t0 = time.perf_counter()
        res = segmenter.segment(f.rgb, f.depth_m, f.intrinsics)
        t += time.perf_counter() - t0
        pred = to_gt_ids(res.classes, res.index)
        acc.add(pred, f.labels)
        acc_valid.add(pred, f.labels, valid_depth(f.depth_m, pred.shape))
        n += 1
    return Score(acc.iou(), n, t, acc_valid.iou())
