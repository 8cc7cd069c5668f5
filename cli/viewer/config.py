"""What the viewer shows and how much of it: the limits that keep a laptop and an ``.rrd`` small."""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import ConfigError


@dataclass
class ViewerConfig:
    """Thinning and drawing sizes of ``stembot view`` (``--max-voxels``, ``--map-period``, ...)."""

    max_voxels: int = 100_000
    """Most boxes drawn for the map. A millimetric map of a whole plant holds more; above this the
    occupied voxels are merged into coarser cells (majority class), so the viewer stays fluid
    and each map entry of an ``.rrd`` stays under ~2 MB."""
    map_period_s: float = 1.0
    """The map is drawn whole (a replica of ``map/delta``), at most this often on the timeline:
    the mapper sends a delta per frame, and redrawing the whole map per delta would make an
    ``.rrd`` grow with the square of the mission."""
    trajectory_period_s: float = 0.5
    """Trajectories are redrawn whole as line strips at most this often, for the same reason."""
    trajectory_max_points: int = 20_000
    """Points kept per trajectory; beyond this every other point is dropped (the ends are kept)."""
    trajectory_min_step_m: float = 0.0005
    """A pose closer than this to the last point kept is not added: a robot that waits would
    otherwise fill the strip with the same point."""
    image_hz: float = 0.0
    """Most images (RGB, depth, labels) logged per second; 0 logs every frame received. The D405
    at 424x240 sends ~0.5 MB per frame, so a long mission saved at full rate is large."""
    arrow_length_m: float = 0.01
    """Length of the drawn n and b vectors of the plan: about the robot's size, so they read as
    directions beside a stem of a few centimetres."""
    max_arrows: int = 40
    """Most plan states that get n and b arrows (evenly spread along the plan)."""
    line_radius_m: float = 0.0015
    """Radius of trajectory and plan lines, in metres (millimetric stems; a 1.5 mm line shows
    at plant scale and does not hide the voxels)."""
    snapshot_retry_s: float = 2.0
    """Live: how often ``map/snapshot`` is asked for again while the map replica has a gap."""

    def __post_init__(self) -> None:
        for name in ("map_period_s", "trajectory_period_s", "image_hz", "snapshot_retry_s", "trajectory_min_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"viewer {name} must be a finite number >= 0, got {v!r}")
        for name in ("arrow_length_m", "line_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"viewer {name} must be > 0, got {v!r}")
        for name in ("max_voxels", "trajectory_max_points", "max_arrows"):
            if getattr(self, name) < 2:
                raise ConfigError(f"viewer {name} must be at least 2, got {getattr(self, name)!r}")

    @property
    def image_period_ns(self) -> int:
        return 0 if self.image_hz <= 0 else int(1e9 / self.image_hz)
