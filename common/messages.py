"""Every message type of the project, with strict msgpack encoding and decoding.

Each message is a dataclass. ``encode()`` gives bytes: a msgpack map holding ``schema`` (the
class name), ``v`` (its version) and one entry per field. ``decode(bytes)`` on a class checks the
schema, the version and every field (type, dtype, shape, allowed values, finiteness of poses)
and raises one ``DecodeError`` naming the message and field at fault, so a service can log and
drop a bad sample and carry on. ``decode_any`` picks the class from the payload's schema.

Conventions: metres, radians, nanosecond timestamps (``time.time_ns()``), 4x4 float64
homogeneous matrices named ``T_a_b`` (maps points from frame b to frame a). Camera frames follow
OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
import math
import time
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional

import numpy as np

from common.codec import decode_array, decode_image, encode_array, encode_image, packb, unpackb
from common.errors import DecodeError


@dataclass(frozen=True)
class ArraySpec:
    """What an array field may hold: dtypes, and a shape pattern (None = any length)."""

    dtypes: tuple[str, ...]
    shape: tuple[Optional[int], ...]
    image: bool = False  # may travel JPEG/PNG-compressed (codec named by ``codec_field``)
    codec_field: str = ""
    finite: bool = False

    def check(self, arr: np.ndarray, what: str) -> np.ndarray:
        if np.dtype(arr.dtype).name not in self.dtypes:
            raise DecodeError(f"{what}: dtype {arr.dtype} not in {self.dtypes}")
        if arr.ndim != len(self.shape) or any(s is not None and s != d for s, d in zip(self.shape, arr.shape)):
            raise DecodeError(f"{what}: shape {arr.shape} does not match {self.shape}")
        if self.finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise DecodeError(f"{what}: contains NaN or infinity")
        return arr


def array(dtypes: str | tuple[str, ...], shape: tuple[Optional[int], ...], *, optional: bool = False,
          image: bool = False, codec_field: str = "", finite: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """Declare an ndarray field with its allowed dtypes and shape pattern."""
    spec = ArraySpec((dtypes,) if isinstance(dtypes, str) else dtypes, shape, image, codec_field, finite)
    kw: dict[str, Any] = {"metadata": {"array": spec, "optional": optional}}
    if default is not dataclasses.MISSING:
        kw["default"] = default
    elif optional:
        kw["default"] = None
    return field(**kw)


def choice(*values: str, default: Any = dataclasses.MISSING) -> Any:
    """Declare a string field restricted to ``values``."""
    kw: dict[str, Any] = {"metadata": {"choices": values}}
    if default is not dataclasses.MISSING:
        kw["default"] = default
    return field(**kw)


def pose_field(optional: bool = False) -> Any:
    return array("float64", (4, 4), optional=optional, finite=True)


def now_ns() -> int:
    return time.time_ns()


REGISTRY: dict[str, type["Message"]] = {}


class Message:
    """Base of all messages: strict encode/decode driven by the dataclass fields."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        cls.SCHEMA = cls.__name__
        REGISTRY[cls.__name__] = cls

    # -- encoding ----------------------------------------------------------------------------
    def to_obj(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            spec: ArraySpec | None = f.metadata.get("array")
            if v is None:
                out[f.name] = None
            elif spec is not None:
                codec = getattr(self, spec.codec_field) if spec.codec_field else "raw"
                out[f.name] = encode_image(v, codec) if spec.image else encode_array(v)
            elif isinstance(v, Message):
                out[f.name] = v.to_obj()
            elif isinstance(v, list) and v and isinstance(v[0], Message):
                out[f.name] = [x.to_obj() for x in v]
            else:
                out[f.name] = v
        return out

    def encode(self) -> bytes:
        obj = self.to_obj()
        obj["schema"] = self.SCHEMA
        obj["v"] = self.VERSION
        return packb(obj)

    # -- decoding ----------------------------------------------------------------------------
    @classmethod
    def from_obj(cls, obj: Any, what: str | None = None):
        what = what or cls.SCHEMA
        if not isinstance(obj, dict):
            raise DecodeError(f"{what}: expected a map, got {type(obj).__name__}")
        hints = _hints(cls)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            name = f"{what}.{f.name}"
            if f.name not in obj:
                if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                    continue
                raise DecodeError(f"{name}: missing")
            kwargs[f.name] = _decode_value(obj[f.name], hints[f.name], f, name, obj)
        try:
            msg = cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise DecodeError(f"{what}: {exc}") from None
        return msg

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview):
        obj = unpackb(data, cls.SCHEMA)
        schema, version = obj.get("schema"), obj.get("v")
        if schema != cls.SCHEMA:
            raise DecodeError(f"{cls.SCHEMA}: payload schema is {schema!r}")
        if version != cls.VERSION:
            raise DecodeError(f"{cls.SCHEMA}.v: version {version!r} is not {cls.VERSION}")
        return cls.from_obj(obj)


def decode_any(data: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any registered type, chosen by its ``schema`` entry."""
    obj = unpackb(data, "message")
    schema = obj.get("schema")
    cls = REGISTRY.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise DecodeError(f"message.schema: unknown schema {schema!r}")
    if obj.get("v") != cls.VERSION:
        raise DecodeError(f"{cls.SCHEMA}.v: version {obj.get('v')!r} is not {cls.VERSION}")
    return cls.from_obj(obj)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


_SCALARS = (type(None), bool, int, float, str)


def _plain(v: Any, depth: int = 0) -> bool:
    """True if ``v`` is built only of msgpack scalars, lists and str-keyed maps."""
    if depth > 8:
        return False
    if isinstance(v, _SCALARS) or isinstance(v, bytes):
        return True
    if isinstance(v, list):
        return all(_plain(x, depth + 1) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _plain(x, depth + 1) for k, x in v.items())
    return False


def _decode_value(v: Any, hint: Any, f: dataclasses.Field, name: str, obj: dict) -> Any:
    optional = False
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        hint = args[0]
        origin = typing.get_origin(hint)
    if v is None:
        if optional or f.metadata.get("optional"):
            return None
        raise DecodeError(f"{name}: must not be null")
    spec: ArraySpec | None = f.metadata.get("array")
    if spec is not None:
        arr = decode_image(v, name) if spec.image else decode_array(v, name)
        return spec.check(arr, name)
    if hint is bool:
        if not isinstance(v, bool):
            raise DecodeError(f"{name}: expected a bool, got {type(v).__name__}")
        return v
    if hint is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise DecodeError(f"{name}: expected an int, got {type(v).__name__}")
        return v
    if hint is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise DecodeError(f"{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if f.metadata.get("finite", True) and not math.isfinite(v):
            raise DecodeError(f"{name}: must be finite")
        return v
    if hint is str:
        if not isinstance(v, str):
            raise DecodeError(f"{name}: expected a string, got {type(v).__name__}")
        choices = f.metadata.get("choices")
        if choices and v not in choices:
            raise DecodeError(f"{name}: {v!r} is not one of {', '.join(choices)}")
        return v
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(v, list):
            raise DecodeError(f"{name}: expected a list, got {type(v).__name__}")
        if isinstance(item, type) and issubclass(item, Message):
            return [item.from_obj(x, f"{name}[{i}]") for i, x in enumerate(v)]
        for i, x in enumerate(v):
            ok = isinstance(x, item) and not (item is int and isinstance(x, bool))
            if item is float and isinstance(x, int) and not isinstance(x, bool):
                ok = True
            if not ok:
                raise DecodeError(f"{name}[{i}]: expected {item.__name__}, got {type(x).__name__}")
        return [float(x) for x in v] if item is float else list(v)
    if origin is dict or hint is dict:
        if not isinstance(v, dict) or not _plain(v):
            raise DecodeError(f"{name}: expected a map of plain values")
        return v
    if isinstance(hint, type) and issubclass(hint, Message):
        return hint.from_obj(v, name)
    raise DecodeError(f"{name}: field type {hint!r} is not decodable")  # a bug in a message class


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------
@dataclass
class Intrinsics(Message):
    """Pinhole intrinsics of the depth image (the RGB image is registered to it)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0 and self.width > 0 and self.height > 0):
            raise ValueError("intrinsics need fx, fy, width, height > 0")

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], float)


@dataclass
class Frame(Message):
    """One RGB-D frame (``camera/rgbd``). Depth in units of 1/``depth_scale`` metres; 0 = invalid."""

    seq: int
    stamp_ns: int
    intrinsics: Intrinsics
    depth_scale: float
    depth: np.ndarray = array("uint16", (None, None), image=True, codec_field="depth_codec")
    rgb: Optional[np.ndarray] = array("uint8", (None, None, 3), optional=True, image=True, codec_field="rgb_codec")
    T_body_camera: np.ndarray = field(default_factory=lambda: np.eye(4), metadata={"array": ArraySpec(("float64",), (4, 4), finite=True)})
    rgb_codec: str = choice("raw", "jpeg", "png", default="raw")
    depth_codec: str = choice("raw", "png", default="raw")
    source: str = ""

    def __post_init__(self) -> None:
        if self.depth_scale <= 0:
            raise ValueError("depth_scale must be > 0 (depth units per metre)")
        h, w = self.depth.shape
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(f"depth is {w}x{h} but intrinsics say {self.intrinsics.width}x{self.intrinsics.height}")
        if self.rgb is not None and self.rgb.shape[:2] != self.depth.shape:
            raise ValueError(f"rgb is {self.rgb.shape[:2]} but depth is {self.depth.shape}")

    def depth_m(self) -> np.ndarray:
        """Depth in metres as float32, 0 where invalid."""
        return self.depth.astype(np.float32) / np.float32(self.depth_scale)


# ---------------------------------------------------------------------------------------------
# SLAM
# ---------------------------------------------------------------------------------------------
TRACKING_STATES = ("ok", "lost", "relocalised")


@dataclass
class Pose(Message):
    """Pose of one processed frame (``slam/pose``), or ground truth (``sim/truth``)."""

    seq: int
    stamp_ns: int
    T_world_camera: np.ndarray = pose_field()
    state: str = choice(*TRACKING_STATES, default="ok")
    inliers: int = 0
    residual: float = 0.0
    latency_ms: float = 0.0
    epoch: int = 0


@dataclass
class Trajectory(Message):
    """Corrected keyframe poses after a loop closure (``slam/trajectory``)."""

    stamp_ns: int
    epoch: int
    seqs: np.ndarray = array("int64", (None,))
    poses: np.ndarray = array("float64", (None, 4, 4), finite=True)
    reason: str = "loop_closure"

    def __post_init__(self) -> None:
        if len(self.seqs) != len(self.poses):
            raise ValueError(f"{len(self.seqs)} seqs for {len(self.poses)} poses")


# ---------------------------------------------------------------------------------------------
# Semantics and map
# ---------------------------------------------------------------------------------------------
SEGMENTER_CLASSES = ["leaves", "trunk", "sky", "light", "wall", "curtain", "grate"]
MAP_CLASSES = ["traversable", "obstacle"]  # free is the reference class (log-odds 0)
NO_LABEL = 255


@dataclass
class Labels(Message):
    """The segmenter contract (``semantics/labels``): class index per pixel (255 = none) and confidence."""

    seq: int
    stamp_ns: int
    classes: list[str]
    index: np.ndarray = array("uint8", (None, None), image=True, codec_field="index_codec")
    confidence: np.ndarray = array(("float32", "float16"), (None, None))
    index_codec: str = choice("raw", "png", default="raw")
    backend: str = ""

    def __post_init__(self) -> None:
        if self.confidence.shape != self.index.shape:
            raise ValueError(f"confidence {self.confidence.shape} and index {self.index.shape} differ")
        if len(self.classes) >= NO_LABEL:
            raise ValueError("at most 254 classes")
        bad = (self.index != NO_LABEL) & (self.index >= len(self.classes))
        if bad.any():
            raise ValueError("index holds a class number beyond the class list")


@dataclass
class MapDelta(Message):
    """Changed voxels with their full new state (``map/delta``); idempotent to apply.

    ``keys`` are integer octree keys (voxel indices, centre at ``(key + 0.5) * resolution``),
    ``logodds`` one row per key over ``classes`` (free is the reference class at 0).
    ``full`` marks the first message of an epoch, which carries the whole map.
    """

    epoch: int
    seq: int
    stamp_ns: int
    resolution: float
    classes: list[str]
    keys: np.ndarray = array("int32", (None, 3))
    logodds: np.ndarray = array(("float32", "float16"), (None, None), finite=True)
    removed: Optional[np.ndarray] = array("int32", (None, 3), optional=True)
    full: bool = False
    frame_seq: int = -1

    def __post_init__(self) -> None:
        if self.resolution <= 0:
            raise ValueError("resolution must be > 0")
        if self.logodds.shape != (len(self.keys), len(self.classes)):
            raise ValueError(f"logodds {self.logodds.shape} for {len(self.keys)} keys and {len(self.classes)} classes")


@dataclass
class MapSnapshot(Message):
    """The whole map at (epoch, seq): the reply of the ``map/snapshot`` queryable."""

    epoch: int
    seq: int
    stamp_ns: int
    resolution: float
    classes: list[str]
    keys: np.ndarray = array("int32", (None, 3))
    logodds: np.ndarray = array(("float32", "float16"), (None, None), finite=True)

    def __post_init__(self) -> None:
        if self.resolution <= 0:
            raise ValueError("resolution must be > 0")
        if self.logodds.shape != (len(self.keys), len(self.classes)):
            raise ValueError(f"logodds {self.logodds.shape} for {len(self.keys)} keys and {len(self.classes)} classes")


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------
PRIMITIVES = ("UP", "DOWN", "LEFT", "RIGHT", "STOP")
ACTION_STATES = ("accepted", "running", "done", "failed", "rejected")


@dataclass
class Action(Message):
    """An action primitive (``cmd/action``). ``magnitude``: metres (UP/DOWN) or radians (LEFT/RIGHT).

    ``deadline_ns`` is the wall time after which the robot must not start it (0 = none).
    """

    id: str
    primitive: str = choice(*PRIMITIVES)
    magnitude: float = 0.0
    duration_s: float = 0.3
    deadline_ns: int = 0
    stamp_ns: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("action id must not be empty")
        if not (0.0 <= self.duration_s <= 60.0):
            raise ValueError("duration_s must be within 0..60 s")
        if self.magnitude < 0:
            raise ValueError("magnitude must be >= 0 (the primitive gives the direction)")


@dataclass
class ActionStatus(Message):
    """Lifecycle of an action (``cmd/status``)."""

    id: str
    state: str = choice(*ACTION_STATES)
    reason: str = ""
    stamp_ns: int = 0


@dataclass
class EStop(Message):
    """Emergency stop (``cmd/estop``): engaged stops the motors at once; released re-arms."""

    engaged: bool
    reason: str = ""
    stamp_ns: int = 0
    source: str = ""


# ---------------------------------------------------------------------------------------------
# Planner
# ---------------------------------------------------------------------------------------------
@dataclass
class Goal(Message):
    """A state goal (a point, optionally normal and heading) or a visibility goal (a target to see)."""

    id: str
    kind: str = choice("state", "visibility", "cancel")
    point: np.ndarray = array("float64", (3,), finite=True)
    normal: Optional[np.ndarray] = array("float64", (3,), optional=True, finite=True)
    heading: Optional[np.ndarray] = array("float64", (3,), optional=True, finite=True)
    stamp_ns: int = 0


@dataclass
class Plan(Message):
    """The current plan (``planner/plan``): states along the path and the primitives between them."""

    goal_id: str
    stamp_ns: int
    path: np.ndarray = array("float64", (None, 3), finite=True)
    normals: np.ndarray = array("float64", (None, 3), finite=True)
    headings: np.ndarray = array("float64", (None, 3), finite=True)
    primitives: list[str] = field(default_factory=list)
    expansions: int = 0
    planning_ms: float = 0.0
    map_epoch: int = 0
    map_seq: int = 0


PLANNER_STATES = ("idle", "planning", "executing", "waiting", "reached", "unreachable", "stopped")


@dataclass
class PlannerStatus(Message):
    """Planner state (``planner/status``) and why it is in it."""

    state: str = choice(*PLANNER_STATES)
    reason: str = ""
    goal_id: str = ""
    step: int = 0
    stamp_ns: int = 0


# ---------------------------------------------------------------------------------------------
# Robot telemetry
# ---------------------------------------------------------------------------------------------
@dataclass
class TofReading(Message):
    """One VL6180X reading (``robot/tof``). ``distance_m`` is NaN-free; ``valid`` false when out of range."""

    stamp_ns: int
    distance_m: float
    valid: bool = True
    nano_ms: int = 0


@dataclass
class RobotState(Message):
    """Motor commands, PID state and link state (``robot/state``)."""

    stamp_ns: int
    connected: bool
    estop: bool = False
    motors: list[float] = field(default_factory=lambda: [0.0, 0.0])
    vertical: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0
    pid_setpoint_m: float = 0.0
    pid_error_m: float = 0.0
    pid_output: float = 0.0
    action_id: str = ""
    moving: bool = False
    fault: str = ""
    firmware: str = ""


@dataclass
class ServiceInfo(Message):
    """What a service is and does (``info/<service>``), published periodically for ``stembot status``."""

    name: str
    stamp_ns: int
    pid: int = 0
    host: str = ""
    version: str = ""
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    started_ns: int = 0
