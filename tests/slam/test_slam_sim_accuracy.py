"""Accuracy and tracking-state behaviour on simulated climbs (D405 model, 424x240, noise on).

Bounds, and why:
- ATE RMSE < 2 mm on a plant climb (up and back down, ~3 cm of stem). The mapper's target is a
  map within 2 mm (one-way Chamfer, the design brief's section 5, kept outside this repository); a pose error beyond that alone would
  make the target unreachable. We measure 0.5-1 mm on the presets (bench/slam.py).
- A bare 20 mm stem seen from 3 cm (the traversal bench: nothing else within the D405's range)
  leaves motion along and about the axis unobserved: it must be reported ``lost``, never ``ok``
  with a made-up pose.
- After the lens is covered for a third of a second while the robot keeps climbing, tracking must
  come back as ``relocalised`` against the keyframes, with the trajectory still within bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.slam.backend import DepthFrame, TrackingState
from services.slam.config import KeyframeConfig, LoopConfig, SlamConfig
from services.slam.evaluation import evaluate
from services.slam.fast_backend import FastBackend
from services.slam.replay import run_backend

pytest.importorskip("sim.sequence")
from services.slam.sources import open_source  # noqa: E402

FRAMES = 50  # at 15 frames/s: 1 mm of climb per frame, turning back after 25


@pytest.fixture(scope="module")
def dracaena():
    src = open_source("sim:dracaena", frames=FRAMES, fps=15.0)
    return list(src.frames()), src.ground_truth


def test_plant_climb_ate_bound(dracaena):
    frames, gt = dracaena
    backend = FastBackend(SlamConfig())
    result = run_backend(backend, frames)
    assert result.tracked_fraction == 1.0, result.states()
    e = evaluate(result.trajectory, gt)
    assert e.matched == FRAMES
    assert e.ate_rmse_m < 0.002



def test_loop_closure_on_the_way_down(dracaena):
    # Dense keyframes and a short window so that, on a 5 cm climb, the way down meets keyframes
    # of the way up that left the local map: they must be found, verified and closed.
    frames, gt = dracaena
    cfg = SlamConfig(keyframes=KeyframeConfig(translation_m=0.004, local_map_keyframes=3),
                     loop=LoopConfig(min_keyframe_gap=4, radius_m=0.02))
    backend = FastBackend(cfg)
    result = run_backend(backend, frames)
    assert result.loop_closures >= 1 and backend.loops.loops
    e = evaluate(result.trajectory, gt)
    assert e.ate_rmse_m < 0.002


def test_covered_lens_is_lost_then_relocalised(dracaena):
    frames, gt = dracaena
    covered = set(range(18, 28))  # 0.67 s at 15 frames/s: longer than tracking.coast_max_s
    feed = [DepthFrame(f.seq, f.stamp_ns, f.intrinsics, f.depth_scale,
                       np.zeros_like(f.depth) if i in covered else f.depth)
            for i, f in enumerate(frames[:40])]
    cfg = SlamConfig()
    result = run_backend(FastBackend(cfg), feed)
    states = [e.state for e in result.estimates]
    t17 = frames[17].stamp_ns
    coasted = {i for i in covered if (frames[i].stamp_ns - t17) * 1e-9 <= cfg.tracking.coast_max_s}
    assert coasted and len(coasted) < len(covered)
    assert all(states[i] is TrackingState.OK and result.estimates[i].reason.startswith("coasting")
               for i in coasted)
    assert all(states[i] is TrackingState.LOST for i in covered - coasted)
    assert states[28] is TrackingState.RELOCALISED
    assert all(s is TrackingState.OK for s in states[29:])
    assert all(s is TrackingState.OK for s in states[:18])
    e = evaluate(result.trajectory, gt[:40])
    assert e.matched == 40 - len(covered - coasted) and e.ate_rmse_m < 0.002


def test_bare_stem_is_degenerate_and_lost():
    src = open_source("sim:bench_20mm", frames=12, fps=15.0)
    result = run_backend(FastBackend(SlamConfig()), src.frames())
    later = result.estimates[1:]
    assert all(e.state is TrackingState.LOST for e in later), [(e.state.value, e.reason) for e in later]
    assert any("degenerate" in e.reason for e in later)
