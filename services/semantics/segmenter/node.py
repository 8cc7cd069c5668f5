"""The segmenter on the bus: ``camera/rgbd`` in, ``semantics/labels`` out.

The only module of the package that touches the bus. One worker loop takes the newest frame
(``LatestInput``: a slot of one, so frames that arrive while one is being labelled are dropped,
never queued), runs the configured backend, and publishes a ``Labels`` message with the frame's
seq and capture time, at most ``max_rate_hz`` times a second (the paper maps at 1 Hz). After a
publication the loop sleeps out the rest of the period and then takes whatever frame is newest,
so labels always describe the freshest frame, not one that waited.

A frame the backend cannot use (``SegmenterError``: wrong size, no RGB for an RGB-only backend)
is logged (rate-limited) and dropped; the service never dies of one.
"""

from __future__ import annotations

from typing import Callable, Optional

from common.errors import ConfigError
from common.messages import Frame, Labels
from common.runtime import Interface, Service
from services.semantics.frame_stats import FrameStats, serve_newest
from services.semantics.segmenter.base import Segmenter, SegmenterError
from services.semantics.segmenter.config import SegmenterConfig
from services.semantics.segmenter.registry import make_segmenter

INTERFACE = Interface(inputs=("camera/rgbd",), outputs=("semantics/labels",))


class SegmenterNode:
    """Glue between the bus and a ``Segmenter``; ``handle`` is the whole per-frame job."""

    def __init__(self, service: Service, config: SegmenterConfig,
                 segmenter: Segmenter | None = None) -> None:
        self.service = service
        service.declare(INTERFACE)
        self.config = config
        self.segmenter = segmenter or make_segmenter(config.segmenter)
        self.frames = service.latest("camera/rgbd", Frame)
        self.labels_out = service.output("semantics/labels", "stream")
        self.stats = FrameStats()
        service.extra_stats = lambda: {"segmenter": {**self.stats.as_dict(), "backend": self.segmenter.name,
                                                     "max_rate_hz": self.config.max_rate_hz}}

    def label(self, frame: Frame) -> Optional[Labels]:
        """Labels of one frame (None, logged, when the backend refuses the frame)."""
        result = self.stats.run(self.service, "segmenter", frame.seq,
                                lambda: self.segmenter.segment(frame.rgb, frame.depth_m(), frame.intrinsics),
                                SegmenterError)
        if result is None:
            return None
        return Labels(seq=frame.seq, stamp_ns=frame.stamp_ns, classes=list(result.classes), index=result.index,
                      confidence=result.confidence, index_codec="png" if self.config.png_index else "raw",
                      backend=self.segmenter.name)

    def handle(self, frame: Frame) -> Optional[Labels]:
        """Label one frame and publish the result."""
        labels = self.label(frame)
        if labels is not None:
            self.labels_out.put(labels)
        return labels

    def run(self) -> None:
        """The worker loop: newest frame, label, publish, rest until the next slot, until stop."""
        serve_newest(self.service, self.frames, self.config.max_rate_hz, self.handle)


def build(service: Service, config: SegmenterConfig,
          segmenter: Segmenter | None = None) -> Callable[[], None]:
    """``run_service`` hook: build the backend (a backend that cannot start, e.g. samclip without
    its weights, is a configuration error: the service exits 2 with the reason), declare the
    input and output, return the worker loop."""
    try:
        node = SegmenterNode(service, config, segmenter)
    except SegmenterError as exc:
        raise ConfigError(str(exc)) from None
    return node.run
