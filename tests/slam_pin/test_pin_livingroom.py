"""The external room-scale sequence through the PIN backend with the ``room`` preset.

Data: ``../shared/datasets/livingroom1_clean_micro`` (ICL-NUIM living room cut, 640x480, depth
in mm, 1-3 m); skipped with a message where the folder is absent (a user's clone has none).
The first 40 frames are read at pixel stride 4 (160x120) to fit CI's CPU budget: about 0.7 m of
camera path. Bound: ATE RMSE < 15 mm. The reference is Open3D's own reconstruction of these
noise-free frames, not exact ground truth (a few mm off); the room preset's neural voxel is 4 cm
and its registration noise floor a quarter of that; the fast backend is held to 25 mm over all
211 frames. Passing here shows that the parameters really scale with range: the same code with
the d405 lengths cannot track this sequence at all (tested below on a few frames).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from services.slam.backend import TrackingState, make_backend  # noqa: E402
from services.slam.config import d405_config, room_config  # noqa: E402
from services.slam.evaluation import evaluate  # noqa: E402

ROOT = Path(__file__).resolve().parents[3] / "shared" / "datasets" / "livingroom1_clean_micro"


def open_or_skip():
    if not (ROOT / "depth").is_dir():
        pytest.skip(f"{ROOT} is absent (the shared data sets are not part of a clone)")
    from services.slam.tum_reader import open_sequence

    return open_sequence(ROOT)


def pin(cfg, stride=4):
    return make_backend(dataclasses.replace(
        cfg, backend="pin", preprocess=dataclasses.replace(cfg.preprocess, pixel_stride=stride),
        pin=dataclasses.replace(cfg.pin, first_iterations=60)))


def test_room_preset_tracks_the_living_room():
    seq = open_or_skip()
    backend = pin(room_config())
    states = [backend.process(f).state for f in seq.frames(stop=40)]
    assert states.count(TrackingState.OK) == 40
    e = evaluate([(s, T) for _, s, T in backend.trajectory()], seq.ground_truth[:40])
    assert e.ate_rmse_m < 0.015, e


def test_d405_lengths_do_not_fit_a_room():
    seq = open_or_skip()
    cfg = d405_config()
    # Same pipeline, robot-scale lengths, room data within range limits that let the points in.
    cfg = dataclasses.replace(cfg, preprocess=dataclasses.replace(cfg.preprocess, max_range_m=4.0))
    backend = pin(cfg, stride=8)
    states = [backend.process(f).state for f in seq.frames(stop=6)]
    assert TrackingState.LOST in states
