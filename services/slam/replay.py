"""Drive a backend over a sequence of frames and collect what it answered (no I/O).

Used by ``slam run``, ``bench/slam.py`` and the accuracy tests, so all three measure the same
thing: the per-frame estimates, the final (loop-corrected) trajectory, and the time spent inside
``process`` (frame decoding and reading are not counted).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from services.slam.backend import DepthFrameLike, PoseEstimate, SlamBackend


@dataclass
class RunResult:
    estimates: list[PoseEstimate] = field(default_factory=list)
    trajectory: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp_ns, T)
    process_s: list[float] = field(default_factory=list)
    loop_closures: int = 0

    @property
    def frames(self) -> int:
        return len(self.estimates)

    @property
    def fps(self) -> float:
        total = sum(self.process_s)
        return len(self.process_s) / total if total > 0 else float("inf")

    def states(self) -> dict[str, int]:
        return dict(Counter(e.state.value for e in self.estimates))

    @property
    def tracked_fraction(self) -> float:
        if not self.estimates:
            return 0.0
        return sum(e.state.value != "lost" for e in self.estimates) / len(self.estimates)


def run_backend(backend: SlamBackend, frames: Iterable[DepthFrameLike],
                limit: int | None = None) -> RunResult:
    """Feed ``frames`` (at most ``limit``) to ``backend``; return estimates and the trajectory."""
    out = RunResult()
    for i, frame in enumerate(frames):
        if limit is not None and i >= limit:
            break
        t0 = time.perf_counter()
        est = backend.process(frame)
        out.process_s.append(time.perf_counter() - t0)
        out.estimates.append(est)
        out.loop_closures += int(est.loop_closed)
        backend.trajectory_updates()  # offline: the final trajectory below has every correction
    out.trajectory = [(stamp, T) for _, stamp, T in backend.trajectory()]
    return out
