"""The copyable minimal segmenter keeps the contract; the ``stembot segmenter`` commands run."""

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np

from common.messages import Frame, Intrinsics, Labels

from segmenter_scenes import LEAF, Cylinder, Rect, Scene

REPO = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location("segmenter_minimal", REPO / "examples/segmenter_minimal/segmenter.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_minimal_example_keeps_the_labels_contract():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=(130, 95, 70)),
                Rect((0.05, 0.0, 0.13), (0.02, 0, 0.0), (0, 0.04, 0), colour=LEAF)])
    rgb, depth_m, gt = sc.render()
    k = sc.intrinsics
    frame = Frame(seq=7, stamp_ns=123, intrinsics=Intrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height),
                  depth_scale=10000.0, depth=np.round(depth_m * 1e4).astype(np.uint16), rgb=rgb)
    labels = Labels.decode(_example().label(Frame.decode(frame.encode())).encode())
    assert (labels.seq, labels.stamp_ns) == (7, 123)
    assert labels.index.shape == depth_m.shape and labels.index.dtype == np.uint8
    assert np.mean(labels.index[gt == 2] == labels.classes.index("leaves")) > 0.95
    assert np.mean(labels.index[gt == 1] == labels.classes.index("trunk")) > 0.95


def _run(argv):
    from services.semantics.segmenter import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p.add_subparsers())
    args = p.parse_args(argv)
    return args.func(args)


def test_cli_backends_lists_every_backend(capsys):
    assert _run(["segmenter", "backends"]) == 0
    out = capsys.readouterr().out
    assert "geometric" in out and "colour" in out and "samclip" in out and "cannot start" in out


def test_cli_eval_prints_iou_as_json(capsys):
    assert _run(["segmenter", "eval", "--plant", "olea", "--views", "1", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["frames"] == 1 and 0.0 <= row["iou_traversable"] <= 1.0 and row["backend"] == "geometric"


def test_cli_eval_of_an_unavailable_backend_says_why(capsys):
    assert _run(["segmenter", "eval", "--plant", "olea", "--views", "1", "--backend", "samclip"]) == 2
    assert "weights_dir" in capsys.readouterr().out


def test_cli_label_writes_pictures(tmp_path, capsys):
    assert _run(["segmenter", "label", "--plant", "ficus", "--views", "1", "--out", str(tmp_path)]) == 0
    files = list(tmp_path.glob("*.png"))
    assert len(files) == 1


def test_registry_and_config():
    import pytest

    from common.config import load_config
    from common.errors import ConfigError
    from services.semantics.segmenter.base import SegmenterError
    from services.semantics.segmenter.config import SegmenterBackendConfig, SegmenterConfig
    from services.semantics.segmenter.registry import BACKENDS, make_segmenter

    assert make_segmenter().name == "geometric"
    assert set(BACKENDS) == {"geometric", "colour", "samclip"}
    with pytest.raises(SegmenterError, match="unknown segmenter backend"):
        make_segmenter(SegmenterBackendConfig(backend="nope"))
    with pytest.raises(ConfigError, match="unknown"):
        load_config(SegmenterConfig, overrides={"segmenter.backend": "nope"}, env={})
    cfg = load_config(SegmenterConfig, env={"STEMBOT_SEGMENTER_SEGMENTER__GEOMETRIC__MAX_DEPTH_M": "0.4"},
                      env_prefix="STEMBOT_SEGMENTER_", overrides={"max_rate_hz": "2"})
    assert cfg.segmenter.geometric.max_depth_m == 0.4 and cfg.max_rate_hz == 2.0


def test_bench_prints_json_rows_with_unavailable_backends_named(capsys):
    from bench.segmenter import main

    assert main(["--quick", "--plants", "olea", "--backends", "colour", "samclip", "--climb-frames", "0", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["backend"] for r in rows] == ["colour", "samclip"]
    assert rows[0]["status"] == "ok" and rows[0]["frames"] == 2 and rows[0]["fps"] > 0
    assert 0.0 <= rows[0]["iou_traversable"] <= 1.0
    assert rows[1]["status"].startswith("unavailable") and rows[1]["iou_traversable"] is None
