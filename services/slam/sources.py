"""Offline frame sources for ``slam run`` and ``bench/slam.py``: ``tum:DIR``, ``mcap:FILE``, ``sim:PLANT``.

Each source yields depth frames (``DepthFrameLike``) in time order and, where it has one, the
ground-truth trajectory and the depth range the data declares; the SLAM preset comes from that
range or the first frames' depths (``FrameSource.choose_preset``), never from the source's
kind. This module does file I/O and may import the simulator; the node never uses it (the
node reads ``camera/rgbd``).

- ``tum:DIR``: a TUM RGB-D folder or the Open3D reconstruction layout (``tum_reader``).
- ``mcap:FILE``: a recording; frames are ``camera/rgbd`` messages (``common.messages.Frame``),
  ground truth is ``sim/truth`` if the recording has it (the simulator publishes it).

Both are read by ``common.datasets``, the one reader of folders and recordings that the
segmenter's and the mapper's offline commands use too.
- ``scene:NAME``: a scene of the simulator's tuning / held-out split (``sim.splits``,
  ``docs/held-out.md``), with its background and depth-noise profile.
- ``sim:PLANT[:SEED]``: a simulated climb (``sim.sequence.climb_sequence``) with the D405 noise
  model; ground truth is the simulator's camera pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from services.slam.backend import DepthFrameLike, SlamError
from services.slam.presets import PresetChoice, choose_for_frames


class SourceError(SlamError):
    """A source spec is malformed or the source cannot be opened."""


@dataclass
class FrameSource:
    """Frames of one sequence, with optional ground truth ``(stamp_ns, T_world_camera)``."""

    name: str
    frames: Callable[[], Iterator[DepthFrameLike]]
    ground_truth: list[tuple[int, np.ndarray]] | None
    depth_range_m: tuple[float, float] | None = None
    """The valid depth the data declares (a folder's ``intrinsics.json``), else None."""
    info: dict[str, Any] = field(default_factory=dict)

    def choose_preset(self, explicit: str | None = None) -> PresetChoice:
        """The SLAM preset for this data (``services.slam.presets``): ``explicit``, else the
        declared depth range, else the depths of the first frames."""
        return choose_for_frames(self.frames(), self.depth_range_m, explicit)

    @property
    def preset(self) -> str:
        """The name of the preset the data calls for (``choose_preset()``)."""
        return self.choose_preset().name


def open_source(spec: str, **kwargs: Any) -> FrameSource:
    """Open ``tum:DIR``, ``mcap:FILE``, ``sim:PLANT[:SEED]`` or ``scene:NAME`` (a scene of the
    simulator's tuning / held-out split, ``sim.splits``). Raises ``SourceError``."""
    kind, sep, arg = spec.partition(":")
    if not sep or not arg:
        raise SourceError(f"source {spec!r} must be tum:DIR, mcap:FILE, sim:PLANT[:SEED] or scene:NAME")
    if kind == "tum":
        return tum_source(arg, **kwargs)
    if kind == "mcap":
        return mcap_source(arg)
    if kind == "scene":
        return scene_source(arg, **kwargs)
    if kind == "sim":
        plant, _, seed = arg.partition(":")
        try:
            seed_i = int(seed) if seed else 0
        except ValueError:
            raise SourceError(f"sim seed {seed!r} is not an integer") from None
        return sim_source(plant, seed_i, **kwargs)
    raise SourceError(f"unknown source kind {kind!r}; use tum:, mcap:, sim: or scene:")


def tum_source(path: str, intrinsics: tuple[float, float, float, float] | None = None,
               **_: Any) -> FrameSource:
    from services.slam.tum_reader import DatasetError, open_sequence

    try:
        seq = open_sequence(path, intrinsics=intrinsics)
    except DatasetError as exc:
        raise SourceError(str(exc)) from exc
    return FrameSource(f"tum:{path}", lambda: seq.frames(), seq.ground_truth, seq.depth_range_m,
                       {"frames": len(seq)})


def mcap_source(path: str) -> FrameSource:
    from common.datasets import DatasetError, mcap_frames, mcap_truth

    try:
        truth = mcap_truth(path)
    except DatasetError as exc:
        raise SourceError(str(exc)) from exc

    def frames() -> Iterator[DepthFrameLike]:
        yield from mcap_frames(path)  # damaged and out-of-order frames skipped, as the node would

    return FrameSource(f"mcap:{path}", frames, truth)


def sim_source(plant: str, seed: int = 0, frames: int = 240, fps: float = 30.0,
               noise: bool = True, up_down: bool = True, **kwargs: Any) -> FrameSource:
    """A simulated climb of ``plant`` (``sim.sequence.climb_sequence``: the robot, the D405
    camera and its noise model). With ``up_down`` the robot turns back half-way and comes down
    the same way, so the second half revisits the first (what loop closure needs)."""
    try:
        from sim.sequence import ClimbController, climb_sequence
    except ImportError as exc:
        raise SourceError(f"the simulator's sequences are not available: {exc}") from exc

    controller = None
    if up_down:
        class UpThenDown(ClimbController):
            """The sequence's controller, driving down after ``turn_s`` seconds."""

            turn_s: float = frames / fps / 2

            def command(self, robot, dt):  # type: ignore[no-untyped-def]
                vertical, yaw, pitch = super().command(robot, dt)
                if robot.time > self.turn_s and vertical > 0:
                    vertical = -vertical
                return vertical, yaw, pitch

        controller = UpThenDown()
    try:
        items = list(climb_sequence(plant, n_frames=frames, seed=seed, fps=fps, noise=noise,
                                    controller=controller, **kwargs))
    except (ValueError, KeyError, TypeError) as exc:  # sim's PlantError is a ValueError
        raise SourceError(f"cannot simulate {plant!r}: {exc}") from exc
    gt = [(int(f.stamp_ns), np.asarray(f.T_world_camera, float)) for f in items]
    return FrameSource(f"sim:{plant}:{seed}", lambda: iter(items), gt, info={"frames": len(items)})


def scene_source(name: str, frames: int = 120, **_: Any) -> FrameSource:
    """A scene of the simulator's split (``sim.splits.find(name)``): its climb with turns round
    the stem, its background and its depth-noise profile; ground truth is the camera pose."""
    try:
        from sim import splits
    except ImportError as exc:
        raise SourceError(f"the simulator's splits are not available: {exc}") from exc
    try:
        spec = splits.find(name)
    except splits.SimError as exc:
        raise SourceError(str(exc)) from None
    items = list(splits.sequence(spec, n_frames=frames))
    gt = [(int(f.stamp_ns), np.asarray(f.T_world_camera, float)) for f in items]
    return FrameSource(f"scene:{name}", lambda: iter(items), gt,
                       info={"frames": len(items), "split": spec.split, "plant": spec.plant})
