"""TUM trajectory files for the SLAM tools: thin names over ``common.datasets.trajectory``, the
project's one TUM trajectory reader and writer (``t tx ty tz qx qy qz qw``, seconds)."""

from __future__ import annotations

from common.datasets.trajectory import TrajectoryError as TrajectoryFileError
from common.datasets.trajectory import read_trajectory as read_tum
from common.datasets.trajectory import tum_line as format_tum
from common.datasets.trajectory import write_trajectory as write_tum

__all__ = ["TrajectoryFileError", "format_tum", "read_tum", "write_tum"]
