"""The PIN backend behind the SlamBackend contract, on simulator sequences."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from services.slam.backend import (  # noqa: E402
    BACKENDS,
    FrameError,
    SlamBackend,
    TrackingState,
    make_backend,
)
from services.slam.evaluation import evaluate  # noqa: E402


def test_registered_in_the_backend_registry_and_satisfies_the_protocol(pin_config):
    assert "pin" in BACKENDS
    backend = make_backend(pin_config())
    assert isinstance(backend, SlamBackend)
    assert backend.name == "pin"
    assert backend.device.type == ("cuda" if torch.cuda.is_available() else "cpu")


def test_climb_sequence_tracks_with_sub_millimetre_ate(climb, climb_run):
    backend, estimates = climb_run
    assert all(e.state is TrackingState.OK for e in estimates), [e.reason for e in estimates]
    assert estimates[0].keyframe and sum(e.keyframe for e in estimates) >= 2
    est = [(stamp, T) for _, stamp, T in backend.trajectory()]
    assert len(est) == len(climb.frames)
    err = evaluate(est, climb.truth)
    # 3.5 cm of climbing with 0.3-2.5 mm depth noise: the map-based registration stays within
    # a quarter of a neural-point voxel (1 mm) over the whole path; drift would show as growth.
    assert err.ate_rmse_m < 0.001, err
    assert err.ate_max_m < 0.002, err
    assert all(e.inliers > 500 and 0 < e.residual < 0.0012 for e in estimates[1:])
    assert all(e.conditioning > 0 for e in estimates[1:])


def test_keyframes_and_trajectory_are_consistent(climb_run):
    backend, estimates = climb_run
    kfs = backend.keyframes()
    assert [k.seq for k in kfs] == [e.seq for e in estimates if e.keyframe]
    traj = {seq: T for seq, _, T in backend.trajectory()}
    for k in kfs:
        np.testing.assert_allclose(traj[k.seq], k.T_world_camera, atol=1e-9)
    assert backend.trajectory_updates() is None  # no loop on a straight climb


def test_bad_frames_raise_and_leave_the_state_alone(climb, pin_config):
    backend = make_backend(pin_config(first_iterations=5, iterations=1))
    backend.process(climb.frames[0])
    with pytest.raises(FrameError):
        backend.process(dataclasses.replace(climb.frames[1], depth=climb.frames[1].depth.astype(np.float32)))
    with pytest.raises(FrameError):
        backend.process(dataclasses.replace(climb.frames[1], depth=climb.frames[1].depth[:10]))
    with pytest.raises(FrameError):
        backend.process(dataclasses.replace(climb.frames[1], stamp_ns=climb.frames[0].stamp_ns))
    assert len(backend.trajectory()) == 1
    assert backend.process(climb.frames[1]).state is TrackingState.OK


def test_blank_frames_are_lost_then_tracking_relocalises(climb, pin_config):
    backend = make_backend(pin_config(iterations=4))
    for f in climb.frames[:4]:
        assert backend.process(f).state is TrackingState.OK
    n_points = len(backend.map)
    blank = dataclasses.replace(climb.frames[4], depth=np.zeros_like(climb.frames[4].depth))
    lost = backend.process(blank)
    assert lost.state is TrackingState.LOST and "points" in lost.reason
    np.testing.assert_allclose(lost.T_world_camera, backend.trajectory()[-1][2])
    lost2 = backend.process(dataclasses.replace(climb.frames[5], depth=np.zeros_like(climb.frames[5].depth)))
    assert lost2.state is TrackingState.LOST
    assert len(backend.map) == n_points  # nothing of a lost frame enters the map
    back = backend.process(climb.frames[6])
    assert back.state is TrackingState.RELOCALISED, back.reason
    assert backend.process(climb.frames[7]).state is TrackingState.OK
    est = dict((s, T) for _, s, T in backend.trajectory())
    truth = dict(climb.truth)
    # The world frame is the first camera; compare relative to it. After 100 ms blind (4.5 mm
    # and 1 degree of motion since the last trusted pose), relocalised without a motion prior:
    # within 2.5 mm (~2 mm measured; tracking alone is within 1 mm).
    T0 = truth[climb.frames[0].stamp_ns]
    for f in (climb.frames[6], climb.frames[7]):
        rel_true = np.linalg.inv(T0) @ truth[f.stamp_ns]
        assert np.linalg.norm(est[f.stamp_ns][:3, 3] - rel_true[:3, 3]) < 0.0025


def test_a_relocalisation_that_fits_worse_than_tracking_did_is_refused(climb, pin_config):
    """After a blackout the search near the last pose can settle on a pose that fits the map
    below ``max_residual_m`` but clearly worse than tracking did (the bench's Monstera climb:
    wrong poses 2-3 cm off, then tracked on). Here the frame after the blackout carries 3 mm of
    extra depth noise: its best fit (1.6 mm) is under the 1.8 mm ceiling but above 1.5x the
    tracking median (~1.0 mm), so it stays lost, and the next clean frame relocalises."""
    backend = make_backend(pin_config(iterations=4))
    for f in climb.frames[:4]:
        assert backend.process(f).state is TrackingState.OK
    backend.process(dataclasses.replace(climb.frames[4], depth=np.zeros_like(climb.frames[4].depth)))
    f = climb.frames[5]
    depth = f.depth.astype(float)
    seen = depth > 0
    depth[seen] += np.random.default_rng(0).normal(0.0, 30.0, int(seen.sum()))  # 3 mm at 1e4 / m
    noisy = backend.process(dataclasses.replace(f, depth=np.clip(depth, 0, 65535).astype(np.uint16)))
    assert noisy.state is TrackingState.LOST and "worse than" in noisy.reason, noisy
    assert noisy.residual < backend.pin.max_residual_m  # the ceiling alone would have let it in
    assert backend.process(climb.frames[6]).state is TrackingState.RELOCALISED


def test_first_frame_without_depth_waits_and_reset_forgets(climb, pin_config):
    backend = make_backend(pin_config(first_iterations=5, iterations=1))
    blank = dataclasses.replace(climb.frames[0], depth=np.zeros_like(climb.frames[0].depth))
    e = backend.process(blank)
    assert e.state is TrackingState.LOST and "start a map" in e.reason
    assert backend.process(climb.frames[1]).state is TrackingState.OK
    assert len(backend.map) > 0
    backend.reset()
    assert len(backend.map) == 0 and backend.keyframes() == [] and backend.trajectory() == []
    e = backend.process(climb.frames[2])
    assert e.state is TrackingState.OK and e.keyframe
    np.testing.assert_allclose(e.T_world_camera, np.eye(4))



def test_loops_close_on_the_way_back_down_and_publish_a_trajectory_update(pin_config):
    from services.slam.config import KeyframeConfig, LoopConfig

    from pin_fixtures import SimSequence, stem_path

    # 4 cm up the stem and back down. A short travel window (2.5 cm) keeps the way up out of the
    # local map on the way down, so returning is found by loop closure, not by tracking.
    seq = SimSequence("dracaena", stem_path(28, step_m=0.003, down_after=14, yaw_amplitude=0.2))
    cfg = dataclasses.replace(pin_config(local_travel_m=0.025),
                              loop=dataclasses.replace(LoopConfig(), min_keyframe_gap=3),
                              keyframes=KeyframeConfig(translation_m=0.008))
    backend = make_backend(cfg)
    estimates = [backend.process(f) for f in seq.frames]
    assert all(e.state is TrackingState.OK for e in estimates)
    assert any(e.loop_closed for e in estimates[15:])
    update = backend.trajectory_updates()
    assert update is not None and backend.trajectory_updates() is None  # cleared once read
    assert [k.id for k in update.keyframes] == [k.id for k in backend.keyframes()]
    seq_of = {k.id: k.seq for k in update.keyframes}
    # Some loop joins a keyframe of the way up to one of the way down.
    assert any(seq_of[i] < 14 < seq_of[j] for i, j in update.loop_edges)
    err = evaluate([(s, T) for _, s, T in backend.trajectory()], seq.truth)
    assert err.ate_rmse_m < 0.0015, err  # 0.7 mm measured


def test_cuda_is_picked_when_present_and_asking_for_it_without_one_is_a_clear_error():
    from services.slam.backend import BackendUnavailable
    from services.slam.pin.device import pick_device

    assert pick_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert pick_device("cpu").type == "cpu"
    if torch.cuda.is_available():
        assert pick_device("cuda").type == "cuda"
    else:
        with pytest.raises(BackendUnavailable):
            pick_device("cuda")
        # The GPU timing script refuses to report a CPU as a GPU (bench/gpu_pin.sh).
        from services.slam.pin import gpu_check

        assert gpu_check.main(["--frames", "1"]) == 2
    with pytest.raises(BackendUnavailable):
        pick_device("not-a-device")


def test_a_bare_stem_is_lost_as_degenerate_not_tracked(pin_config):
    """A bare cylinder leaves the slide along and the turn about its axis unobserved: the pose
    is not trusted (the fast backend's measure and floor). Without the check the Ficus climb
    was "tracked" while PIN slid 0.3 m along the trunk."""
    from services.slam.sources import open_source

    backend = make_backend(pin_config(first_iterations=60))
    states = [backend.process(f) for f in open_source("sim:bench_20mm", frames=4).frames()]
    assert states[0].state is TrackingState.OK  # the map starts from the first frame
    later = states[1:]
    assert all(e.state is TrackingState.LOST for e in later), [(e.state, e.reason) for e in later]
    assert any("degenerate" in e.reason for e in later), [e.reason for e in later]


@pytest.mark.parametrize("every", [1, 3, 10])
def test_frames_are_mapped_at_the_configured_rate(climb, pin_config, every):
    """The first frame, every keyframe and every ``map_every_frames``-th tracked frame since the
    last mapped one are mapped; the others are registered only."""
    backend = make_backend(pin_config(first_iterations=20, iterations=1, map_every_frames=every))
    expected, last = 0, None
    for i, f in enumerate(climb.frames[:8]):
        e = backend.process(f)
        assert e.state is TrackingState.OK, (e.state, e.reason)
        if last is None or e.keyframe or i - last >= every:
            expected, last = expected + 1, i
        assert backend.mapper.frames_mapped == expected, (i, every)
    if every == 10:
        assert expected < 8  # some frames were registered only
