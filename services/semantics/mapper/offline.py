"""The mapper on recordings and data-set folders: ``stembot map build --source``.

Frames, poses and labels go into a ``Mapper`` through the same calls the node makes
(``on_frame``, ``on_pose``, ``on_labels``: the fusion buffer matches them by frame seq, and each
complete observation is fused into the semantic OcTree by ``Mapper.fuse``), so an offline map is
the map the live service would have built from the same messages. Poses and labels are computed
before fusion (ground truth, a trajectory file, an offline SLAM run, a label folder or a
segmenter backend) and handed over as the ``Pose`` and ``Labels`` messages their services would
publish. No bus; the CLI does the file I/O around it.

Offline there are no loop-closure corrections to re-integrate (an offline SLAM run hands over
its final, corrected trajectory), so the observation store is kept at its minimum.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Iterable, Optional

import numpy as np

from common.messages import Frame, Labels, MapSnapshot, Pose
from services.semantics.mapper.config import MapperConfig
from services.semantics.mapper.mapper import Mapper


def offline_config(cfg: Optional[MapperConfig] = None) -> MapperConfig:
    """``cfg`` with the store at its minimum (nothing is re-integrated offline)."""
    cfg = cfg or MapperConfig()
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, store_max=2))


@dataclass
class BuildStats:
    frames: int = 0          # frames offered
    fused: int = 0           # frames fused into the tree
    no_pose: int = 0         # frames without a pose (lost by SLAM, or absent from the trajectory)
    mismatched: int = 0      # label images of another size than the depth

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class OfflineMapper:
    """A ``Mapper`` fed frame by frame with the frame's pose and labels."""

    def __init__(self, cfg: Optional[MapperConfig] = None) -> None:
        self.mapper = Mapper(offline_config(cfg), epoch=0)
        self.stats = BuildStats()

    def add(self, frame: Frame, T_world_camera: Optional[np.ndarray], labels: Labels) -> bool:
        """Offer one frame; ``T_world_camera`` None is a lost pose (never fused). True if fused."""
        self.stats.frames += 1
        before = self.mapper.stats.fused
        m = self.mapper
        m.on_frame(frame)
        if T_world_camera is None:
            m.on_pose(Pose(seq=frame.seq, stamp_ns=frame.stamp_ns, T_world_camera=np.eye(4), state="lost"))
            self.stats.no_pose += 1
            return False
        m.on_pose(Pose(seq=frame.seq, stamp_ns=frame.stamp_ns,
                       T_world_camera=np.asarray(T_world_camera, np.float64), state="ok"))
        m.on_labels(labels)
        fused = m.stats.fused > before
        self.stats.fused += int(fused)
        self.stats.mismatched = m.buffer.mismatched
        return fused

    def snapshot(self) -> MapSnapshot:
        return self.mapper.snapshot()


def build_map(items: Iterable[tuple[Frame, Optional[np.ndarray], Labels]], cfg: Optional[MapperConfig] = None,
              step: Optional[Callable[[], None]] = None) -> OfflineMapper:
    """Fuse ``(frame, T_world_camera or None, labels)`` items in order; returns the mapper."""
    om = OfflineMapper(cfg)
    for frame, T, labels in items:
        om.add(frame, T, labels)
        if step is not None:
            step()
    return om
