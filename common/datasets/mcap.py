"""Frames and ground truth out of an MCAP recording, as the live services received them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional

import numpy as np

from common.datasets.format import DatasetError
from common.errors import DecodeError
from common.messages import Frame


# -- MCAP recordings ------------------------------------------------------------------------------
FRAME_KEYS = ("stembot/*/camera/rgbd",)


def mcap_frames(path: str | Path, keys: Optional[Iterable[str]] = None, *,
                on_bad: Optional[Callable[[Exception], None]] = None,
                increasing: bool = True) -> Iterator[Frame]:
    """``camera/rgbd`` frames of a recording (``keys``: key expressions, default every robot's),
    in log order. A payload that does not decode is skipped (``on_bad`` is told); with
    ``increasing`` a frame not later than the one before is skipped too (a replay loop, a
    restarted camera), as the SLAM node would refuse it."""
    from common.recording import RecordingError, read_mcap

    last = None
    try:
        for rec in read_mcap(path, list(keys or FRAME_KEYS)):
            try:
                f = Frame.decode(rec.payload)
            except DecodeError as exc:
                if on_bad is not None:
                    on_bad(exc)
                continue
            if increasing and last is not None and f.stamp_ns <= last:
                continue
            last = f.stamp_ns
            yield f
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None


def mcap_truth(path: str | Path) -> Optional[list[tuple[int, np.ndarray]]]:
    """The simulator's ground-truth camera poses (``sim/truth``) in a recording, or None."""
    from common.messages import Pose
    from common.recording import RecordingError, read_mcap

    out = []
    try:
        for rec in read_mcap(path, ["stembot/*/sim/truth"]):
            try:
                p = Pose.decode(rec.payload)
            except DecodeError:
                continue
            out.append((int(p.stamp_ns), np.asarray(p.T_world_camera, float)))
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None
    return out or None


@dataclass


class McapRecording:
    """Frames of a recording for offline tools: counted once on open, read lazily after."""

    path: Path
    count: int
    ground_truth: Optional[list[tuple[int, np.ndarray]]]
    keys: Optional[list[str]] = None

    def __len__(self) -> int:
        return self.count

    def frames(self, with_rgb: bool = True) -> Iterator[Frame]:
        for f in mcap_frames(self.path, self.keys):
            if not with_rgb:
                f.rgb = None
            yield f


def open_mcap(path: str | Path, keys: Optional[Iterable[str]] = None) -> McapRecording:
    """Open a recording and count its frames; ``DatasetError`` when it has none."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"recording {str(p)!r} does not exist")
    n = sum(1 for _ in mcap_frames(p, keys))
    if n == 0:
        raise DatasetError(f"{p}: no decodable camera/rgbd frames")
    return McapRecording(p, n, mcap_truth(p), list(keys) if keys else None)
