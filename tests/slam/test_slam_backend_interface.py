from types import SimpleNamespace

import numpy as np
import pytest

from services.slam.backend import (
    BACKENDS,
    BackendUnavailable,
    DepthFrame,
    FrameError,
    Intrinsics,
    SlamBackend,
    TrackingState,
    make_backend,
)
from services.slam.config import SlamConfig

K = Intrinsics(200.0, 200.0, 63.5, 47.5, 128, 96)


def _frame(seq, stamp, depth=None, k=K, scale=10000.0):
    if depth is None:
        # A four-sided pyramid pointing at the camera from 20-30 cm: every direction constrained.
        v, u = np.mgrid[0:k.height, 0:k.width]
        z = 0.2 + 0.0012 * np.abs(u - 64) + 0.0015 * np.abs(v - 48)
        depth = np.round(z * scale).astype(np.uint16)
    return DepthFrame(seq, stamp, k, scale, depth)


def test_registry_and_protocol():
    assert set(BACKENDS) >= {"fast", "pin"}
    backend = make_backend(SlamConfig())
    assert isinstance(backend, SlamBackend) and backend.name == "fast"
    with pytest.raises(BackendUnavailable):
        make_backend(SlamConfig(backend="nope"))


def test_first_frame_defines_the_world_and_bad_frames_change_nothing():
    backend = make_backend(SlamConfig(initial_pose=tuple(np.eye(4).ravel())))
    est = backend.process(_frame(0, 1000))
    assert est.state is TrackingState.OK and est.keyframe
    assert np.allclose(est.T_world_camera, np.eye(4))
    with pytest.raises(FrameError):
        backend.process(_frame(1, 500))  # time going backwards
    with pytest.raises(FrameError):
        backend.process(_frame(2, 2000, depth=np.zeros((96, 128), np.float32)))
    with pytest.raises(FrameError):
        backend.process(_frame(3, 3000, depth=np.zeros((10, 10), np.uint16)))
    with pytest.raises(FrameError):
        # a frame from elsewhere (any object with the six fields) may carry what a message never could
        backend.process(_frame(4, 4000, k=SimpleNamespace(fx=0.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)))
    assert len(backend.keyframes()) == 1 and len(backend.trajectory()) == 1
    # The same view again tracks fine (nothing was corrupted by the bad frames).
    est = backend.process(_frame(5, 5000))
    assert est.state is TrackingState.OK and np.allclose(est.T_world_camera, np.eye(4), atol=1e-3)
    assert backend.trajectory_updates() is None


def test_empty_view_is_lost_then_relocalises():
    backend = make_backend(SlamConfig())
    backend.process(_frame(0, 0))
    # lens covered longer than the constant-velocity prediction may carry a frame
    blank = _frame(1, 600_000_000, depth=np.zeros((96, 128), np.uint16))
    est = backend.process(blank)
    assert est.state is TrackingState.LOST and "inliers" in est.reason
    est = backend.process(_frame(2, 633_000_000))
    assert est.state is TrackingState.RELOCALISED
    assert np.allclose(est.T_world_camera, np.eye(4), atol=2e-3)
    assert backend.process(_frame(3, 666_000_000)).state is TrackingState.OK


def test_a_briefly_covered_lens_is_coasted_and_tracking_goes_on():
    backend = make_backend(SlamConfig())
    backend.process(_frame(0, 0))
    blank = _frame(1, 33_000_000, depth=np.zeros((96, 128), np.uint16))
    est = backend.process(blank)
    assert est.state is TrackingState.OK and est.reason.startswith("coasting") and not est.keyframe
    est = backend.process(_frame(2, 66_000_000))
    assert est.state is TrackingState.OK and not est.reason
    assert np.allclose(est.T_world_camera, np.eye(4), atol=2e-3)
    assert len(backend.trajectory()) == 3


def test_no_map_until_there_is_geometry():
    backend = make_backend(SlamConfig())
    est = backend.process(_frame(0, 0, depth=np.zeros((96, 128), np.uint16)))
    assert est.state is TrackingState.LOST and not backend.keyframes()
    backend.reset()
    assert backend.process(_frame(1, 10)).state is TrackingState.OK


def test_the_base_class_says_what_a_backend_does_not_support():
    """The node asks the backend (``SlamBackend``'s defaults), never probes it by name or ``getattr``."""
    from services.slam.fast_backend import FastBackend

    base = SlamBackend()
    assert base.uses_odometry is False and base.slide_axis is None
    assert base.local_map_points() is None
    assert base.resume(np.eye(4), np.zeros((500, 3))) is False
    base.reanchor(np.eye(4))  # ignored: such a backend keeps its initial pose
    fast = FastBackend(SlamConfig())
    assert fast.uses_odometry is True and fast.slide_axis is not None
    assert fast.resume(np.eye(4), np.zeros((3, 3))) is False  # too few points: a new map at the pose
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, 4000), rng.uniform(-0.05, 0.05, 4000),
                           0.2 + 0.02 * np.sin(rng.uniform(0, 6, 4000))])
    assert fast.resume(np.eye(4), pts) is True
    assert len(fast.local_map_points()) > 0
