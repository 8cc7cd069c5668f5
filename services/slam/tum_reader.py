"""Read RGB-D sequences from folders for SLAM: a thin view of ``common.datasets``, the project's
one reader of data-set folders (the TUM RGB-D layout with ``intrinsics.json``, and Open3D's
reconstruction layout; ``docs/datasets.md``).

``open_sequence`` keeps the SLAM tools' defaults: a folder with neither ``intrinsics.json`` nor
``intrinsics`` gets the PrimeSense camera (fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480,
scaled to the image), and frames are decoded without colour unless asked. Frames are
``common.messages.Frame`` (a ``DepthFrameLike``), seq = index in the folder. File I/O only: used by
the offline tools and tests, never by the node.
"""

from __future__ import annotations

from pathlib import Path

from common.datasets import PRIMESENSE, DatasetError, DatasetFolder, open_folder, read_log

PRIMESENSE_DEFAULT = PRIMESENSE  # fx, fy, cx, cy for 640x480 (Open3D's default)
Sequence = DatasetFolder

__all__ = ["DatasetError", "Sequence", "open_sequence", "read_log", "PRIMESENSE_DEFAULT"]


def open_sequence(root: str | Path, intrinsics: tuple[float, float, float, float] | None = None,
                  fps: float = 30.0) -> DatasetFolder:
    """Open a TUM or Open3D-layout folder (``common.datasets.open_folder``). Raises ``DatasetError``."""
    return open_folder(root, intrinsics, default_intrinsics=True, fps=fps)
