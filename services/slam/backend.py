"""The SLAM backend interface: what every backend takes, what it returns, and how one is chosen.

A backend is a pure computation: it is fed depth frames one at a time and answers each with a
``PoseEstimate``. It does no I/O and knows nothing of Zenoh; ``node.py`` and the offline tools
(``cli.py``, ``bench/slam.py``) drive any backend through this interface alone, so a new backend
(``services/slam/pin/``, PIN-SLAM style) plugs in by adding one entry to ``BACKENDS``.

Contract of a backend (``SlamBackend``):

- ``process(frame)`` takes one ``DepthFrameLike`` (the project's ``common.messages.Frame`` is one;
  so is ``DepthFrame`` below) and returns the pose of that frame's camera in the world frame, with a
  tracking state:

  * ``ok``: tracked against the map; the frame may have been fused into the map.
  * ``lost``: the pose could not be trusted (too few inliers, a jump in the residual, degenerate
    geometry such as a bare cylinder seen too closely). ``T_world_camera`` is then the backend's best
    guess (the last trusted pose), nothing of the frame enters the map, and consumers (the planner)
    must stop. Every following frame is tried against the keyframes until one relocalises.
  * ``relocalised``: the first trusted pose after ``lost``, found by registration against a stored
    keyframe. Tracking continues as ``ok`` from the next frame.

  Frames must arrive with increasing ``stamp_ns``; a frame with bad content (wrong dtype, shape,
  non-positive intrinsics) raises ``FrameError`` and leaves the backend's state unchanged.
- ``trajectory_updates()`` returns the corrected keyframe poses after a loop closure (every
  keyframe, not only the moved ones) and clears it; ``None`` when no loop was closed since the
  previous call. A consumer that missed an update loses nothing: the next one is complete.
- ``keyframes()`` returns the current (corrected) keyframe poses.
- ``trajectory()`` returns one pose per frame that was tracked (``ok``/``relocalised``), each
  re-expressed through its reference keyframe so that loop-closure corrections reach every frame;
  this is what the offline tools write as the estimated trajectory.
- ``reset()`` forgets the map and starts again at the identity.

Poses are 4x4 float64 ``T_world_camera`` (maps camera-frame points into the world frame), camera
frame OpenCV (x right, y down, z forward), metres. The world frame of a backend is its first
tracked camera frame unless ``SlamConfig.initial_pose`` says otherwise.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Protocol, runtime_checkable

import numpy as np

from common.messages import Intrinsics  # noqa: F401  (re-exported for the readers)

from common.errors import StembotError

if TYPE_CHECKING:  # the config imports nothing from here at run time; avoid the cycle
    from services.slam.config import SlamConfig


class SlamError(StembotError):
    """Base of the SLAM service's own errors."""


class FrameError(SlamError, ValueError):
    """A frame handed to a backend is malformed (dtype, shape, intrinsics, time going backwards)."""


class BackendUnavailable(SlamError):
    """The configured backend is unknown or its optional dependencies are missing."""


class TrackingState(str, enum.Enum):
    """Tracking state published with every pose (the ``Pose.state`` field)."""

    OK = "ok"
    LOST = "lost"
    RELOCALISED = "relocalised"


@runtime_checkable
class DepthFrameLike(Protocol):
    """What a backend reads from a frame. ``common.messages.Frame`` satisfies it as it is."""

    seq: int
    stamp_ns: int
    intrinsics: Intrinsics  # anything with fx, fy, cx, cy, width, height
    depth_scale: float  # depth units per metre (D405: 10000, TUM: 5000, ICL/Open3D: 1000)
    depth: np.ndarray  # uint16 HxW, 0 = no measurement


@dataclass(frozen=True)
class DepthFrame:
    """A depth frame for offline use (readers, simulator, tests), shaped like ``DepthFrameLike``."""

    seq: int
    stamp_ns: int
    intrinsics: Intrinsics
    depth_scale: float
    depth: np.ndarray
    rgb: np.ndarray | None = None


@dataclass(frozen=True)
class PoseEstimate:
    """A backend's answer for one frame (maps one to one onto ``common.messages.Pose``).

    ``inliers`` is the number of source points with an accepted correspondence in the final
    registration step; ``residual`` is the robust RMS of their point-to-model distances (metres).
    Both are 0 for the very first frame, which defines the map.
    """

    seq: int
    stamp_ns: int
    T_world_camera: np.ndarray
    state: TrackingState
    inliers: int
    residual: float
    conditioning: float = 0.0  # smallest eigenvalue of the normalised registration Hessian
    keyframe: bool = False  # this frame became a keyframe
    loop_closed: bool = False  # a loop closure was accepted while processing this frame
    reason: str = ""  # why the state is what it is (for logs; empty when ok)
    dead_reckoning: bool = False
    """``ok`` from the commanded motion alone (nothing in range to register): consumers and logs
    tell such a stretch by this flag, never by the wording of ``reason``."""


@dataclass(frozen=True)
class KeyframePose:
    """A keyframe's identity and its current (possibly loop-corrected) pose."""

    id: int
    seq: int
    stamp_ns: int
    T_world_camera: np.ndarray


@dataclass(frozen=True)
class TrajectoryUpdate:
    """All keyframe poses after one pose-graph optimisation (the ``slam/trajectory`` content)."""

    stamp_ns: int  # stamp of the frame during which the loop was closed
    keyframes: list[KeyframePose] = field(default_factory=list)
    loop_edges: list[tuple[int, int]] = field(default_factory=list)  # accepted (from_id, to_id)


class SlamBackend:
    """The interface every SLAM backend implements (the contract: the module docstring), and
    its defaults: a backend subclasses this and overrides what it supports, so the node asks
    the backend and never probes it by name or ``getattr``."""

    name: str = "base"
    uses_odometry: bool = False
    """``process`` takes ``odometry=`` (the commanded motion, ``services.slam.odometry``)."""
    slide_axis = None
    """The learnt slide axis (``odometry.SlideAxis``, ``angle_rad``) where the backend learns one."""
    supports_mesh: bool = False
    """``mesh()`` gives the backend's map as a triangle mesh (an implicit surface: pin)."""

    def process(self, frame: DepthFrameLike, odometry=None) -> PoseEstimate:
        """The pose of ``frame``'s camera in the world frame, with its tracking state."""
        raise NotImplementedError

    def trajectory_updates(self) -> TrajectoryUpdate | None:
        """All corrected keyframe poses after a loop closure (then cleared); None: no new loop."""
        raise NotImplementedError

    def keyframes(self) -> list[KeyframePose]:
        """The current (corrected) keyframe poses."""
        raise NotImplementedError

    def trajectory(self) -> list[tuple[int, int, np.ndarray]]:
        """(seq, stamp_ns, T_world_camera) of every tracked frame, through its keyframe."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the map and start again at the initial pose."""
        raise NotImplementedError

    def mesh(self):
        """The map as a mesh (``services.slam.pin.surface.Mesh``); only where ``supports_mesh``."""
        raise NotImplementedError(f"backend {self.name!r} has no surface to mesh")

    def reanchor(self, T_world_camera: np.ndarray) -> None:
        """Before the first frame: the world pose of the first tracked frame (the start pose
        the node measured, ``services.slam.start_pose``). Default: ignored (the backend keeps
        ``initial_pose``)."""

    def local_map_points(self) -> np.ndarray | None:
        """World-frame points of the tracking window, for the resume file; None: nothing to save."""
        return None

    def resume(self, T_world_camera: np.ndarray, points_world: np.ndarray) -> bool:
        """Start again after a crash from a saved pose and map; False: not supported (the node
        then starts a new map at the saved pose)."""
        return False


BackendFactory = Callable[["SlamConfig"], SlamBackend]


def _make_fast(config: "SlamConfig") -> SlamBackend:
    from services.slam.fast_backend import FastBackend

    return FastBackend(config)


def _make_pin(config: "SlamConfig") -> SlamBackend:
    # The PIN-SLAM-style backend lives in services/slam/pin/ and needs torch; it is optional.
    try:
        from services.slam.pin import make_pin_backend  # type: ignore[attr-defined]
    except ImportError as exc:
        raise BackendUnavailable(
            f"backend 'pin' is not available ({exc}); it needs services/slam/pin and torch "
            "(pip install '.[torch]'); use backend 'fast' meanwhile"
        ) from exc
    return make_pin_backend(config)


# The registry: backend name -> factory. Explicit, no import side effects.
BACKENDS: dict[str, BackendFactory] = {
    "fast": _make_fast,
    "pin": _make_pin,
}


def make_backend(config: "SlamConfig") -> SlamBackend:
    """Build the backend that ``config.backend`` names. Raises ``BackendUnavailable``."""
    try:
        factory = BACKENDS[config.backend]
    except KeyError:
        raise BackendUnavailable(
            f"unknown SLAM backend {config.backend!r}; known: {', '.join(sorted(BACKENDS))}"
        ) from None
    return factory(config)


def check_next_frame(frame: DepthFrameLike, last_stamp: int | None) -> int:
    """``check_frame``, plus: frames come in time order. Returns the frame's stamp."""
    check_frame(frame)
    stamp = int(frame.stamp_ns)
    if last_stamp is not None and stamp <= last_stamp:
        raise FrameError(f"frame stamp {stamp} is not after the previous one {last_stamp}")
    return stamp


def check_frame(frame: DepthFrameLike) -> None:
    """Raise ``FrameError`` unless ``frame`` carries a usable uint16 depth image and intrinsics."""
    try:
        depth = frame.depth
        k = frame.intrinsics
        fx, fy, cx, cy = float(k.fx), float(k.fy), float(k.cx), float(k.cy)
        w, h = int(k.width), int(k.height)
        scale = float(frame.depth_scale)
        int(frame.stamp_ns), int(frame.seq)
    except (AttributeError, TypeError, ValueError) as exc:
        raise FrameError(f"frame lacks a field a SLAM backend needs: {exc}") from exc
    if not isinstance(depth, np.ndarray) or depth.dtype != np.uint16 or depth.ndim != 2:
        raise FrameError(
            "depth must be a uint16 HxW array, got "
            f"{getattr(depth, 'dtype', type(depth))} {getattr(depth, 'shape', '')}"
        )
    if depth.shape != (h, w):
        raise FrameError(f"depth shape {depth.shape} does not match intrinsics {w}x{h}")
    if not (fx > 0 and fy > 0 and np.isfinite([fx, fy, cx, cy]).all()):
        raise FrameError(f"bad intrinsics fx={fx} fy={fy} cx={cx} cy={cy}")
    if not (scale > 0 and np.isfinite(scale)):
        raise FrameError(f"depth_scale must be positive, got {scale}")
