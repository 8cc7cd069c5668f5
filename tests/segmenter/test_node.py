"""The segmenter node over the in-process bus, and the service as its own process over Zenoh."""

import threading
import time

import numpy as np
import pytest

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Frame, Intrinsics, Labels
from common.runtime import Service
from services.semantics.segmenter.base import SegmenterError
from services.semantics.segmenter.config import SegmenterConfig
from services.semantics.segmenter.node import SegmenterNode, build
from services.semantics.segmenter.vocabulary import VOCABULARY

from segmenter_scenes import BARK, LEAF, Cylinder, Rect, Scene

SCENE = Scene([Cylinder((0, 0, 0.15), (0.1, 1, 0), 0.01, colour=BARK),
               Rect((0.05, 0.0, 0.13), (0.02, 0, 0.006), (0, 0.04, 0.01), colour=LEAF)])
K = Intrinsics(fx=SCENE.intrinsics.fx, fy=SCENE.intrinsics.fy, cx=SCENE.intrinsics.cx, cy=SCENE.intrinsics.cy,
               width=SCENE.intrinsics.width, height=SCENE.intrinsics.height)


def _frame(seq, rgb=True):
    img, depth_m, _ = SCENE.render(noise_m=0.0003, seed=seq)
    return Frame(seq=seq, stamp_ns=1_000_000 + seq * 33_000_000, intrinsics=K, depth_scale=10000.0,
                 depth=np.round(depth_m * 10000).astype(np.uint16), rgb=img if rgb else None)


def _sent(bus, keys, topic, cls):
    return [cls.decode(p) for k, p in bus.sent if k == keys.topic(topic)]


def test_labels_carry_the_frame_seq_stamp_and_vocabulary():
    bus, keys = MemoryBus(), Keys("r1")
    with Service("segmenter", bus, keys) as svc:
        node = SegmenterNode(svc, SegmenterConfig())
        for i in range(2):
            node.handle(_frame(i))
    out = _sent(bus, keys, "semantics/labels", Labels)
    assert [m.seq for m in out] == [0, 1]
    assert out[1].stamp_ns == 1_000_000 + 33_000_000
    assert out[0].classes == list(VOCABULARY) and out[0].backend == "geometric"
    assert out[0].index.shape == (240, 424) and out[0].index_codec == "png"
    _, _, gt = SCENE.render()
    assert np.mean(out[0].index[gt == 1] == VOCABULARY.index("trunk")) > 0.9
    assert node.stats.processed == 2


class _Refusing:
    name = "refusing"

    def segment(self, rgb, depth_m, intrinsics):
        raise SegmenterError("no RGB in this frame")


def test_a_frame_the_backend_refuses_is_dropped_and_the_node_goes_on():
    bus, keys = MemoryBus(), Keys()
    with Service("segmenter", bus, keys) as svc:
        node = SegmenterNode(svc, SegmenterConfig(), segmenter=_Refusing())
        assert node.handle(_frame(0)) is None
    assert node.stats.bad_frames == 1 and not _sent(bus, keys, "semantics/labels", Labels)


def test_rate_limit_takes_the_newest_frame_after_each_rest():
    bus, keys = MemoryBus(), Keys()
    frames = [_frame(i) for i in range(6)]
    cfg = SegmenterConfig(max_rate_hz=4.0)
    with Service("segmenter", bus, keys) as svc:
        node = SegmenterNode(svc, cfg)
        worker = threading.Thread(target=node.run, daemon=True)
        svc.start()
        worker.start()
        t0 = time.monotonic()
        for f in frames:                      # a burst: far faster than the node's 4 Hz
            bus.put(keys.topic("camera/rgbd"), f.encode())
            time.sleep(0.01)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(m.seq == 5 for m in _sent(bus, keys, "semantics/labels", Labels)):
            time.sleep(0.05)
        svc.stop()
        worker.join(5)
        elapsed = time.monotonic() - t0
    out = _sent(bus, keys, "semantics/labels", Labels)
    assert 1 <= len(out) <= int(elapsed * 4.0) + 1
    assert out[-1].seq == 5                   # the newest frame was labelled; older ones dropped
    assert [m.seq for m in out] == sorted(m.seq for m in out)


def test_samclip_without_weights_is_a_configuration_error():
    from common.errors import ConfigError

    cfg = SegmenterConfig()
    cfg.segmenter.backend = "samclip"
    with Service("segmenter", MemoryBus(), Keys()) as svc:
        with pytest.raises(ConfigError, match="weights_dir|samclip needs"):
            build(svc, cfg)


def test_main_refuses_samclip_without_weights_and_names_the_files(tmp_path, procs):
    p = procs.run("--backend", "samclip", "--no-multicast", "--set", f"segmenter.samclip.weights_dir={tmp_path}",
                  module="services.semantics.segmenter", timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    text = p.stdout + p.stderr
    assert "sam_vit_b_01ec64.pth" in text and "open_clip_pytorch_model.bin" in text


def test_service_process_publishes_labels_over_zenoh(procs, zh):
    got = zh.Received(Labels)
    frame = _frame(0).encode()
    with zh.listening_bus("segtest") as (bus, keys, port):
        sub = bus.subscribe(keys.topic("semantics/labels"), got)
        pub = bus.publisher(keys.topic("camera/rgbd"), "stream")
        proc = procs.service("services.semantics.segmenter", port, "segtest", "--backend", "geometric",
                             "--set", "max_rate_hz=20")
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and len(got) < 2:
                pub.put(frame)
                time.sleep(0.1)
        finally:
            rc, out = procs.finish(proc)
            sub.undeclare()
    labels = got.items()
    assert len(labels) >= 2, out
    assert labels[0].backend == "geometric" and labels[0].classes == list(VOCABULARY)
    assert rc == 0, out
