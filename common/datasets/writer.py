"""The folder writer: frames, labels and ground truth written in the format the reader opens."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from common.datasets.format import TUM_DEPTH_SCALE, DatasetError
from common.datasets.images import write_labels
from common.datasets.trajectory import stamp_name, write_trajectory
from common.messages import Intrinsics


# -- the folder writer ----------------------------------------------------------------------------
class FolderWriter:
    """Writes a data-set folder frame by frame (the simulator's exporter and ``stembot segment``)."""

    def __init__(self, root: str | Path, depth_scale: float = TUM_DEPTH_SCALE) -> None:
        self.root = Path(root)
        self.depth_scale = float(depth_scale)
        self.rgb_lines = ["# color images", "# timestamp filename"]
        self.depth_lines = ["# depth maps", "# timestamp filename"]
        self.truth: list[tuple[int, np.ndarray]] = []
        self.intrinsics: Optional[Intrinsics] = None
        self.count = 0
        for d in ("rgb", "depth"):
            (self.root / d).mkdir(parents=True, exist_ok=True)

    def add(self, stamp_ns: int, depth: np.ndarray, depth_scale: float, intrinsics: Intrinsics,
            rgb: Optional[np.ndarray] = None, labels: Optional[np.ndarray] = None,
            T_world_camera: Optional[np.ndarray] = None) -> str:
        """Write one frame (depth converted to the folder's units); returns its name."""
        import cv2

        if self.intrinsics is None:
            self.intrinsics = intrinsics
        elif (intrinsics.width, intrinsics.height) != (self.intrinsics.width, self.intrinsics.height):
            raise DatasetError("all frames of a folder must have the same size")
        ts = stamp_name(stamp_ns)
        d = np.asarray(depth, np.float64) * (self.depth_scale / float(depth_scale))
        cv2.imwrite(str(self.root / "depth" / f"{ts}.png"), np.clip(np.rint(d), 0, 65535).astype(np.uint16))
        self.depth_lines.append(f"{ts} depth/{ts}.png")
        if rgb is not None:
            cv2.imwrite(str(self.root / "rgb" / f"{ts}.png"), np.ascontiguousarray(rgb[:, :, ::-1]))
            self.rgb_lines.append(f"{ts} rgb/{ts}.png")
        if labels is not None:
            write_labels(self.root / "labels", ts, labels)
        if T_world_camera is not None:
            self.truth.append((int(stamp_ns), np.asarray(T_world_camera, float)))
        self.count += 1
        return ts

    def close(self) -> int:
        """Write the lists and ``intrinsics.json``; returns the number of frames."""
        (self.root / "rgb.txt").write_text("\n".join(self.rgb_lines) + "\n")
        (self.root / "depth.txt").write_text("\n".join(self.depth_lines) + "\n")
        if self.truth:
            write_trajectory(self.root / "groundtruth.txt", self.truth, "ground truth trajectory")
        if self.intrinsics is not None:
            info = dict(self.intrinsics.as_dict(), depth_scale=self.depth_scale)
            (self.root / "intrinsics.json").write_text(json.dumps(info, indent=2) + "\n")
        return self.count
