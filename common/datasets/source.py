"""One source spec for the offline commands: ``--source tum:DIR|mcap:FILE`` and its flags."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator, Optional, Sequence

import numpy as np

from common.datasets.folder import DatasetFolder, open_folder, parse_intrinsics_arg
from common.datasets.format import DatasetError
from common.datasets.mcap import McapRecording, open_mcap
from common.datasets.trajectory import stamp_name
from common.messages import Frame


# -- one source spec for the offline commands -----------------------------------------------------
@dataclass


class Source:
    """What ``--source tum:DIR|mcap:FILE`` opened: named frames, optional labels and ground truth."""

    spec: str
    kind: str  # "tum" or "mcap"
    folder: Optional[DatasetFolder] = None
    recording: Optional[McapRecording] = None
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.folder) if self.folder is not None else len(self.recording)  # type: ignore[arg-type]

    @property
    def ground_truth(self) -> Optional[list[tuple[int, np.ndarray]]]:
        return (self.folder or self.recording).ground_truth  # type: ignore[union-attr]

    @property
    def has_labels(self) -> bool:
        return self.folder is not None and self.folder.has_labels

    def items(self, with_rgb: bool = True, every: int = 1, limit: Optional[int] = None,
              with_labels: bool = True) -> Iterator[tuple[str, Frame, Optional[np.ndarray]]]:
        """``(name, frame, labels)`` of every ``every``-th frame (at most ``limit``); labels are the
        folder's ``labels/`` image (None without, or unless ``with_labels``). Names are the depth
        images' (folders) or ``%.6f`` capture seconds (recordings), as label files are named."""
        every = max(1, every)
        n = 0
        if self.folder is not None:
            for i in range(0, len(self.folder), every):
                if limit is not None and n >= limit:
                    return
                yield (self.folder.entries[i].name, self.folder.frame(i, with_rgb),
                       self.folder.labels(i) if with_labels else None)
                n += 1
            return
        assert self.recording is not None
        for i, f in enumerate(self.recording.frames(with_rgb)):
            if i % every:
                continue
            if limit is not None and n >= limit:
                return
            yield stamp_name(f.stamp_ns), f, None
            n += 1


def open_source(spec: str, intrinsics: Optional[Sequence[float]] = None,
                depth_scale: Optional[float] = None, default_intrinsics: bool = False) -> Source:
    """Open ``tum:DIR`` (a data-set folder) or ``mcap:FILE`` (a recording). ``DatasetError``."""
    kind, sep, arg = str(spec).partition(":")
    if not sep or not arg or kind not in ("tum", "mcap"):
        raise DatasetError(f"source {spec!r} must be tum:DIR (a data-set folder) or mcap:FILE (a recording)")
    if kind == "tum":
        folder = open_folder(arg, intrinsics, depth_scale, default_intrinsics=default_intrinsics)
        return Source(spec, kind, folder=folder,
                      info={"frames": len(folder), "layout": folder.layout, "intrinsics": folder.intrinsics_from})
    if intrinsics is not None or depth_scale is not None:
        raise DatasetError("--intrinsics and --depth-scale apply to folders; a recording's frames carry their own")
    rec = open_mcap(arg)
    return Source(spec, kind, recording=rec, info={"frames": len(rec)})


def source_arguments(p: Any) -> None:
    """The ``--source``, ``--intrinsics`` and ``--depth-scale`` flags of the offline commands."""
    p.add_argument("--source", required=True, metavar="tum:DIR|mcap:FILE",
                   help="a data-set folder (TUM layout + intrinsics.json, docs/datasets.md) or a recording")
    p.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                   help="camera intrinsics for a folder without intrinsics.json (override it otherwise)")
    p.add_argument("--depth-scale", type=float, metavar="UNITS_PER_M",
                   help="depth PNG units per metre (default: intrinsics.json's, else 5000 as TUM)")


def source_from_args(args: Any) -> Source:
    k = parse_intrinsics_arg(args.intrinsics) if getattr(args, "intrinsics", None) else None
    return open_source(args.source, k, getattr(args, "depth_scale", None))
