"""A node that runs a backend on each frame (the segmenter, the detector): one piece of code
times the backend, counts and logs what it refused, and paces the newest-frame worker loop."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, TypeVar

import numpy as np

from common.runtime import Service

T = TypeVar("T")


@dataclass
class FrameStats:
    processed: int = 0
    bad_frames: int = 0
    process_ms: list[float] = field(default_factory=list)

    def run(self, service: Service, what: str, seq: int, job: Callable[[], T],
            refused: type[Exception]) -> Optional[T]:
        """``job()`` timed; None (logged, counted) when the backend refuses the frame with ``refused``."""
        t0 = time.perf_counter()
        try:
            out = job()
        except refused as exc:
            self.bad_frames += 1
            service._warn.warning(f"{what}:bad-frame", "dropped a frame", seq=seq, error=str(exc))
            return None
        self.processed += 1
        self.process_ms.append((time.perf_counter() - t0) * 1e3)
        del self.process_ms[:-1000]
        return out

    def as_dict(self) -> dict[str, Any]:
        recent = self.process_ms[-100:]
        return {"processed": self.processed, "bad_frames": self.bad_frames,
                "process_ms_mean": round(float(np.mean(recent)), 2) if recent else 0.0}


def serve_newest(service: Service, frames: Any, max_rate_hz: float, handle: Callable[[Any], Any]) -> None:
    """The worker loop: the newest frame (``LatestInput``), ``handle`` it, then rest out the rest of
    the ``1 / max_rate_hz`` period, until the service stops. Frames that arrive meanwhile are
    dropped, so each result describes the freshest frame, not one that waited."""
    period = 1.0 / max_rate_hz
    while not service.stopping:
        frame = frames.get(timeout=0.5)
        if frame is None:
            continue
        t0 = time.monotonic()
        handle(frame)
        rest = period - (time.monotonic() - t0)
        if rest > 0 and service.wait(rest):
            break
