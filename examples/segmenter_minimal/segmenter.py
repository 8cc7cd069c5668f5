"""A minimal segmenter that keeps the ``semantics/labels`` contract: copy it, replace ``segment``.

It reads the newest frame on ``stembot/<robot>/camera/rgbd``, labels it, and writes
``stembot/<robot>/semantics/labels``. The labelling here is deliberately simple (colour only:
green is leaves, warm brown is trunk, the rest is wall); put your model in ``segment``. Any
program that does what ``main`` does can replace the project's segmenter; the mapper cannot
tell them apart.

    python examples/segmenter_minimal/segmenter.py --connect tcp/127.0.0.1:7447
    python examples/segmenter_minimal/segmenter.py --robot r1 --rate 2

The contract (docs/segmenter-contract.md): a ``Labels`` message (``common.messages``) with the
frame's ``seq`` and ``stamp_ns``, ``classes`` (the vocabulary, or your own names), ``index``
uint8 HxW with 255 = no label, ``confidence`` float32 HxW in [0, 1]. The mapper keeps
``trunk`` (traversable) and ``leaves`` (obstacle) pixels above its confidence gate.
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np
import zenoh

from common.messages import Frame, Labels

CLASSES = ["leaves", "trunk", "sky", "light", "wall", "curtain", "grate"]
NONE = 255


def segment(rgb: np.ndarray | None, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Your model goes here: (index uint8 HxW, confidence float32 HxW) for one frame."""
    h, w = depth_m.shape
    index = np.full((h, w), NONE, np.uint8)
    conf = np.zeros((h, w), np.float32)
    if rgb is None:
        return index, conf
    f = rgb.astype(np.float32)
    s = f.sum(axis=2) + 1e-6
    r, g, b = f[..., 0] / s, f[..., 1] / s, f[..., 2] / s
    green = (2 * g - r - b) - (1.4 * r - g) > 0          # ExG - ExR > 0: foliage
    brown = (r > g) & (g > b) & ~green                   # warm, not green: bark
    index[green], conf[green] = CLASSES.index("leaves"), 0.8
    index[brown], conf[brown] = CLASSES.index("trunk"), 0.6
    rest = ~green & ~brown & (depth_m > 0)
    index[rest], conf[rest] = CLASSES.index("wall"), 0.5
    return index, conf


def label(frame: Frame) -> Labels:
    """The whole contract: the frame's seq and stamp, the class names, index and confidence."""
    index, conf = segment(frame.rgb, frame.depth_m())
    return Labels(seq=frame.seq, stamp_ns=frame.stamp_ns, classes=CLASSES, index=index, confidence=conf,
                  index_codec="png", backend="minimal-example")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", action="append", default=[], help="zenoh endpoint, e.g. tcp/router:7447")
    ap.add_argument("--robot", default="stembot", help="robot id in the keys (default stembot)")
    ap.add_argument("--rate", type=float, default=1.0, help="most labels per second (the paper: 1)")
    args = ap.parse_args()

    conf = zenoh.Config()
    if args.connect:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    newest: dict = {}
    ready = threading.Event()

    def on_frame(sample: zenoh.Sample) -> None:        # never blocks: keep the newest payload only
        newest["payload"] = sample.payload.to_bytes()
        ready.set()

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"stembot/{args.robot}/camera/rgbd", on_frame)
        pub = session.declare_publisher(f"stembot/{args.robot}/semantics/labels",
                                        congestion_control=zenoh.CongestionControl.DROP)
        try:
            while True:
                if not ready.wait(0.5):
                    continue
                ready.clear()
                t0 = time.monotonic()
                try:
                    frame = Frame.decode(newest.pop("payload"))
                except Exception as exc:                # a bad frame is dropped, never fatal
                    print(f"dropped a bad frame: {exc}")
                    continue
                pub.put(label(frame).encode())
                time.sleep(max(0.0, 1.0 / args.rate - (time.monotonic() - t0)))
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
