"""Constants of the data-set folder format (``docs/datasets.md``) and its one error type."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from common.errors import StembotError
from common.labels import LABEL_NAMES  # noqa: F401  (re-exported: the labels/ PNGs' ids)

TUM_DEPTH_SCALE = 5000.0      # TUM RGB-D: 1/5000 m per unit
OPEN3D_DEPTH_SCALE = 1000.0   # Open3D reconstruction layout (ICL-NUIM): millimetres
PRIMESENSE = (525.0, 525.0, 319.5, 239.5)  # fx, fy, cx, cy at 640x480 (TUM's and Open3D's default)
MAX_DT_S = 0.02               # depth <-> colour association window (TUM's associate.py)
CONFIDENCE_SCALE = 65535.0    # confidence/ PNGs: 16-bit, value / 65535
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")


class DatasetError(StembotError):
    """A data-set folder or recording is missing files, holds unreadable or inconsistent ones, or
    lacks what the caller needs (intrinsics, poses, labels). The text names the file."""


def data_lines(path: Path) -> Iterator[tuple[int, str]]:
    """``(line number, stripped line)`` of a text file of the format, blank and ``#`` lines left out
    (``rgb.txt``, ``depth.txt``, TUM trajectories all share this)."""
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield n, line
