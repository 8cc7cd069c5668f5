"""Every message type of the project, with strict msgpack encoding and decoding.

Each message is a dataclass. ``encode()`` gives bytes: a msgpack map holding ``schema`` (the
class name), ``v`` (its version) and one entry per field, followed by the raw bytes of large
arrays, which the map references (``common/codec.py`` has the exact layout). ``decode(bytes)`` on
a class checks the schema, the version and every field (type, dtype, shape, allowed values,
finiteness of poses, every out-of-band reference) and raises one ``DecodeError`` naming the
message and field at fault, so a service can log and drop a bad sample and carry on.
``decode_any`` picks the class from the payload's schema. What to check per field is worked out
once per class (``_Plan``), not per message.

Conventions: metres, radians, nanosecond timestamps (``time.time_ns()``), 4x4 float64
homogeneous matrices named ``T_a_b`` (maps points from frame b to frame a). Camera frames follow
OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
import math
import time
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Optional

import numpy as np

from common.codec import (Segments, Tail, decode_array, decode_image, encode_array, encode_image, packb,
                          unpack_payload)
from common.errors import DecodeError


@dataclass(frozen=True)
class ArraySpec:
    """What an array field may hold: dtypes, and a shape pattern (None = any length)."""

    dtypes: tuple[str, ...]
    shape: tuple[Optional[int], ...]
    image: bool = False  # may travel JPEG/PNG-compressed (codec named by ``codec_field``)
    codec_field: str = ""
    finite: bool = False
    # worked out once: ``dtype.name`` and a generator over the shape cost ~8 us per check
    _strs: frozenset = field(init=False, repr=False, compare=False)
    _fixed: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_strs", frozenset(np.dtype(d).newbyteorder("<").str for d in self.dtypes))
        object.__setattr__(self, "_fixed", tuple((i, s) for i, s in enumerate(self.shape) if s is not None))

    def check(self, arr: np.ndarray, what: str) -> np.ndarray:
        if arr.dtype.str not in self._strs:
            raise DecodeError(f"{what}: dtype {arr.dtype} not in {self.dtypes}")
        shape = arr.shape
        if len(shape) != len(self.shape) or any(shape[i] != s for i, s in self._fixed):
            raise DecodeError(f"{what}: shape {shape} does not match {self.shape}")
        if self.finite and arr.dtype.kind == "f" and not _all_finite(arr):
            raise DecodeError(f"{what}: contains NaN or infinity")
        return arr


def _all_finite(arr: np.ndarray) -> bool:
    """True if no element is NaN or infinite. For small arrays (poses) the flags are read as bytes:
    ``np.isfinite(a).all()`` costs ~2 us there, nearly all of it the reduction's overhead."""
    if arr.size <= 256:
        return b"\x00" not in np.isfinite(arr).tobytes()
    return bool(np.isfinite(arr).all())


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
    """Base of all messages: strict encode/decode driven by the dataclass fields.

    Each class is compiled once, on first use, into a ``_Plan``: per field, its kind and checks
    (optional, ArraySpec, allowed strings, nested class). Encoding and decoding then run the plan
    and do no typing introspection per message."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        cls.SCHEMA = cls.__name__
        REGISTRY[cls.__name__] = cls

    # -- encoding ----------------------------------------------------------------------------
    def to_obj(self, tail: Tail | None = None) -> dict[str, Any]:
        """The field map of this message. Array bytes go to ``tail`` when given and large;
        without one every array is inline (a plain msgpack map, e.g. for tests and tools)."""
        out: dict[str, Any] = {}
        for name, kind, spec in _plan(type(self)).encoders:
            v = getattr(self, name)
            if v is None or kind == _PLAIN:
                out[name] = v
            elif kind == _ARRAY:
                out[name] = encode_array(v, tail)
            elif kind == _IMAGE:
                out[name] = encode_image(v, getattr(self, spec.codec_field) if spec.codec_field else "raw", tail=tail)
            elif kind == _MESSAGE:
                out[name] = v.to_obj(tail)
            else:  # a list of messages
                out[name] = [x.to_obj(tail) for x in v]
        return out

    def encode(self) -> bytes:
        """The payload: the msgpack map (schema, v, fields), then the tail of large arrays."""
        tail = Tail()
        obj: dict[str, Any] = {"schema": self.SCHEMA, "v": self.VERSION}
        obj.update(self.to_obj(tail))
        return tail.join(packb(obj))

    # -- decoding ----------------------------------------------------------------------------
    @classmethod
    def from_obj(cls, obj: Any, what: str | None = None, tail: Segments | None = None):
        """Build a message from a decoded field map (``tail``: the payload's out-of-band bytes)."""
        what = what or cls.SCHEMA
        if not isinstance(obj, dict):
            raise DecodeError(f"{what}: expected a map, got {type(obj).__name__}")
        kwargs: dict[str, Any] = {}
        for name, decode, nullable, required in _plan(cls).decoders:
            try:
                v = obj[name]
            except KeyError:
                if required:
                    raise DecodeError(f"{what}.{name}: missing") from None
                continue
            if v is None:
                if not nullable:
                    raise DecodeError(f"{what}.{name}: must not be null")
                kwargs[name] = None
            else:
                kwargs[name] = decode(v, what, name, tail)
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise DecodeError(f"{what}: {exc}") from None

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview):
        obj, tail = unpack_payload(data, cls.SCHEMA)
        schema, version = obj.get("schema"), obj.get("v")
        if schema != cls.SCHEMA:
            raise DecodeError(f"{cls.SCHEMA}: payload schema is {schema!r}")
        if version != cls.VERSION:
            raise DecodeError(f"{cls.SCHEMA}.v: version {version!r} is not {cls.VERSION}")
        return cls._decode_top(obj, tail)

    @classmethod
    def _decode_top(cls, obj: dict[str, Any], tail: Segments | None):
        msg = cls.from_obj(obj, cls.SCHEMA, tail)
        if tail is not None:
            tail.finish(cls.SCHEMA)  # every byte after the map belongs to exactly one field
        return msg


def decode_any(data: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any registered type, chosen by its ``schema`` entry."""
    obj, tail = unpack_payload(data, "message")
    schema = obj.get("schema")
    cls = REGISTRY.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise DecodeError(f"message.schema: unknown schema {schema!r}")
    if obj.get("v") != cls.VERSION:
        raise DecodeError(f"{cls.SCHEMA}.v: version {obj.get('v')!r} is not {cls.VERSION}")
    return cls._decode_top(obj, tail)


# -- the per-class plans -------------------------------------------------------------------------
_PLAIN, _ARRAY, _IMAGE, _MESSAGE, _MESSAGES = "plain", "array", "image", "message", "messages"
Decoder = Callable[[Any, str, str, Optional[Segments]], Any]  # (value, message path, field, tail)


@dataclass(frozen=True)
class _Plan:
    """What encoding and decoding do with each field of one class, worked out once."""

    encoders: tuple[tuple[str, str, Optional[ArraySpec]], ...]  # (name, kind, spec)
    decoders: tuple[tuple[str, Decoder, bool, bool], ...]        # (name, decode, nullable, required)


_PLANS: dict[type, _Plan] = {}


def _plan(cls: type) -> _Plan:
    plan = _PLANS.get(cls)
    if plan is None:
        plan = _PLANS[cls] = _compile(cls)
    return plan


def _compile(cls: type) -> _Plan:
    """The plan of ``cls``; a field type that cannot travel is a bug in the class (``TypeError``)."""
    hints = typing.get_type_hints(cls)
    encoders, decoders = [], []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        hint, nullable = hints[f.name], bool(f.metadata.get("optional"))
        if typing.get_origin(hint) in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(hint) if a is not type(None)]
            nullable = nullable or len(args) < len(typing.get_args(hint))
            hint = args[0]
        spec: ArraySpec | None = f.metadata.get("array")
        kind = _ARRAY if spec is not None and not spec.image else _IMAGE if spec is not None else _PLAIN
        if spec is None and isinstance(hint, type) and issubclass(hint, Message):
            kind = _MESSAGE
        elif spec is None and typing.get_origin(hint) is list:
            (item,) = typing.get_args(hint)
            if isinstance(item, type) and issubclass(item, Message):
                kind = _MESSAGES
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING  # type: ignore[misc]
        encoders.append((f.name, kind, spec))
        decoders.append((f.name, _decoder(cls, f, hint, spec), nullable, required))
    return _Plan(tuple(encoders), tuple(decoders))


def _decoder(cls: type, f: dataclasses.Field, hint: Any, spec: ArraySpec | None) -> Decoder:
    """A function that checks and converts one (non-null) field value."""
    if spec is not None:
        decode_arr = decode_image if spec.image else decode_array
        check = spec.check

        def dec_array(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            where = f"{what}.{name}"
            return check(decode_arr(v, where, tail), where)
        return dec_array
    if hint is bool:
        def dec_bool(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not bool:
                raise DecodeError(f"{what}.{name}: expected a bool, got {type(v).__name__}")
            return v
        return dec_bool
    if hint is int:
        def dec_int(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not int:  # msgpack gives exact types; a bool is not an int here
                raise DecodeError(f"{what}.{name}: expected an int, got {type(v).__name__}")
            return v
        return dec_int
    if hint is float:
        finite = f.metadata.get("finite", True)

        def dec_float(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            t = type(v)
            if t is not float and t is not int:
                raise DecodeError(f"{what}.{name}: expected a number, got {t.__name__}")
            v = float(v)
            if finite and not math.isfinite(v):
                raise DecodeError(f"{what}.{name}: must be finite")
            return v
        return dec_float
    if hint is str:
        choices = f.metadata.get("choices")
        allowed = frozenset(choices) if choices else None

        def dec_str(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not str:
                raise DecodeError(f"{what}.{name}: expected a string, got {type(v).__name__}")
            if allowed is not None and v not in allowed:
                raise DecodeError(f"{what}.{name}: {v!r} is not one of {', '.join(choices)}")
            return v
        return dec_str
    if typing.get_origin(hint) is list:
        (item,) = typing.get_args(hint)
        if isinstance(item, type) and issubclass(item, Message):
            def dec_messages(v: Any, what: str, name: str, tail: Segments | None) -> Any:
                if type(v) is not list:
                    raise DecodeError(f"{what}.{name}: expected a list, got {type(v).__name__}")
                return [item.from_obj(x, f"{what}.{name}[{i}]", tail) for i, x in enumerate(v)]
            return dec_messages
        if item not in (bool, int, float, str):
            raise TypeError(f"{cls.__name__}.{f.name}: list of {item!r} cannot travel")
        ok = (float, int) if item is float else (item,)

        def dec_list(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not list:
                raise DecodeError(f"{what}.{name}: expected a list, got {type(v).__name__}")
            for i, x in enumerate(v):
                if type(x) not in ok:
                    raise DecodeError(f"{what}.{name}[{i}]: expected {item.__name__}, got {type(x).__name__}")
            return [float(x) for x in v] if item is float else v
        return dec_list
    if hint is dict or typing.get_origin(hint) is dict:
        def dec_dict(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not dict or not _plain(v):
                raise DecodeError(f"{what}.{name}: expected a map of plain values")
            return v
        return dec_dict
    if isinstance(hint, type) and issubclass(hint, Message):
        def dec_message(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            return hint.from_obj(v, f"{what}.{name}", tail)
        return dec_message
    raise TypeError(f"{cls.__name__}.{f.name}: field type {hint!r} cannot travel")


_SCALARS = (type(None), bool, int, float, str, bytes)


def _plain(v: Any, depth: int = 0) -> bool:
    """True if ``v`` is built only of msgpack scalars, lists and str-keyed maps."""
    if depth > 8:
        return False
    if isinstance(v, _SCALARS):
        return True
    if isinstance(v, list):
        return all(_plain(x, depth + 1) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _plain(x, depth + 1) for k, x in v.items())
    return False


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

    @property
    def K(self) -> np.ndarray:
        return self.matrix()

    def as_dict(self) -> dict:
        """The six numbers (as written to a dataset's ``intrinsics.json``)."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}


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
    ``radius_m`` (LEFT/RIGHT): the stem's radius at the contact, about which the turn is made.
    The yaw wheels roll on the bark at a fixed surface speed, so the same turn takes twice as
    long on a stem twice as thick; 0 = unknown: the bridge's nominal stem (8 mm).
    """

    id: str
    primitive: str = choice(*PRIMITIVES)
    magnitude: float = 0.0
    duration_s: float = 0.3
    deadline_ns: int = 0
    radius_m: float = 0.0
    stamp_ns: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("action id must not be empty")
        if not (0.0 <= self.duration_s <= 60.0):
            raise ValueError("duration_s must be within 0..60 s")
        if self.magnitude < 0:
            raise ValueError("magnitude must be >= 0 (the primitive gives the direction)")
        if not (0.0 <= self.radius_m <= 1.0):
            raise ValueError("radius_m must be within 0..1 m (0: the bridge's nominal stem)")


@dataclass
class ActionStatus(Message):
    """Lifecycle of an action (``cmd/status``).

    ``duration_s`` (``running``): how long the motion runs as the bridge timed it, which is longer
    than the action's ``duration_s`` when its magnitude needs more than full effort (0: not given).
    """

    id: str
    state: str = choice(*ACTION_STATES)
    reason: str = ""
    stamp_ns: int = 0
    duration_s: float = 0.0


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
    yaw_rate_rad_s: float = 0.0
    """Turn rate round the stem at full yaw command for the latest motion (the bridge's yaw
    surface speed over the action's ``radius_m``): what integrates ``yaw`` into an angle.
    0 = not given (a bridge before this field): the nominal rate."""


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
