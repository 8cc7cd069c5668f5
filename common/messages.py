"""Every message type of the project, with strict msgpack encoding and decoding.

Each message is a dataclass. ``encode()`` gives bytes: a msgpack map holding ``schema`` (the
class name), ``v`` (its version) and one entry per field, followed by the raw bytes of large
arrays, which the map references (``common/codec.py`` has the exact layout). ``decode(bytes)`` on
a class checks the schema, the version and every field (type, dtype, shape, allowed values,
finiteness of poses, every out-of-band reference) and raises one ``DecodeError`` naming the
message and field at fault, so a service can log and drop a bad sample and carry on.
``decode_any`` picks the class from the payload's schema. What to check per field is worked out
once per class (``_Plan``), not per message, and written out as one straight-line encoder and
decoder per class (``common/compiled_codec.py``); a value those do not take as it is goes the
generic way, which decides and names the error.

Each field states its value range (``number``, ``integer``, ``stamp``, ``count``; array fields a
largest shape and, for poses, rigidity), and ``encode()`` checks what ``decode`` checks: a message
a receiver would refuse raises ``EncodeError`` at its sender instead of leaving it, so no service
publishes a non-finite state or a turn about a 5e-324 m stem.

Conventions: metres, radians, nanosecond timestamps (``time.time_ns()``), 4x4 float64
homogeneous matrices named ``T_a_b`` (maps points from frame b to frame a). Camera frames follow
OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
import types
import typing
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Callable, ClassVar, Optional

import numpy as np

from common.codec import (MaxShape, Segments, Tail, check_max_shape, decode_array, decode_image, encode_array,
                          encode_image, packb, unpack_payload)
from common.compiled_codec import FastDecoder, FastEncoder, FieldInfo
from common.compiled_codec import build as build_fast
from common.errors import DecodeError, EncodeError

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
# Tolerance of the rigid-pose check on |R^T R - I|, |det R - 1| and the last row: float32
# round-off (~1e-7), poses chained over a long run and TUM quaternions printed with 4 decimals
# (~1e-4) all pass; a scale or shear of 0.1 % or more, or a reflection, does not.
RIGID_TOL = 1e-3
# The largest camera image, (height, width): the D405's largest mode (common.d405.MODES), which
# also holds the TUM / ICL-NUIM datasets (640x480). Checked on the declared shape before decoding.
CAMERA_MAX_HW = (720, 1280)
# Depth units per metre: 1 (metre steps, 65 km range) .. 1e6 (micrometre steps, 6.5 cm range).
# D405 10000, TUM 5000, ICL-NUIM / Open3D 1000.
DEPTH_SCALE_RANGE = (1.0, 1e6)
# Hosts' clocks (NTP/chrony on the rig's LAN) agree within this: a stamp further in the receiver's
# future than this is not a fresh one but a bad clock or a forged message (``stamp_is_fresh``).
CLOCK_OFFSET_S = 0.5


@dataclass(frozen=True)
class ArraySpec:
    """What an array field may hold: dtypes, and a shape pattern (None = any length)."""

    dtypes: tuple[str, ...]
    shape: tuple[Optional[int], ...]
    image: bool = False  # may travel JPEG/PNG-compressed (codec named by ``codec_field``)
    codec_field: str = ""
    finite: bool = False
    max_shape: MaxShape = None  # the largest size per dimension, checked before an image is decoded
    rigid: bool = False  # (..., 4, 4) rigid transforms: rotation orthonormal, det +1, last row 0 0 0 1
    # worked out once: ``dtype.name`` and a generator over the shape cost ~8 us per check
    _strs: frozenset = field(init=False, repr=False, compare=False)
    _fixed: tuple = field(init=False, repr=False, compare=False)
    # (dtype str, shape, nbytes, struct format) of a small fixed-shape float array (a 4x4 pose),
    # else None: such an array is checked on its values as Python floats, with no numpy call per
    # check, which is most of a pose message's encoding and decoding time otherwise
    small: Optional[tuple[str, tuple[int, ...], int, str]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_strs", frozenset(np.dtype(d).newbyteorder("<").str for d in self.dtypes))
        object.__setattr__(self, "_fixed", tuple((i, s) for i, s in enumerate(self.shape) if s is not None))
        small = None
        dt = np.dtype(self.dtypes[0]).newbyteorder("<")
        # dims of at least 2: a msgpack True compares equal to 1, and the fast path compares lists
        if (len(self.dtypes) == 1 and not self.image and dt.kind == "f" and self.shape
                and all(s is not None and s >= 2 for s in self.shape) and (not self.rigid or self.shape == (4, 4))):
            n = math.prod(self.shape)  # type: ignore[arg-type]
            if n * dt.itemsize < 2048:  # codec.INLINE_MAX: always inline
                small = (dt.str, tuple(self.shape), n * dt.itemsize, f"<{n}{dt.char}")
        object.__setattr__(self, "small", small)

    def check_values(self, vals: list[float] | tuple[float, ...], what: str) -> None:
        """Finiteness and rigidity of a ``small`` array given as its values in C order."""
        if (self.finite or self.rigid) and not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):
            raise DecodeError(f"{what}: contains NaN or infinity")  # (a finite sum can overflow: then each)
        if self.rigid:
            bad = rigid_error16(vals)
            if bad:
                raise DecodeError(f"{what}: not a rigid transform ({bad})")

    def check(self, arr: np.ndarray, what: str) -> np.ndarray:
        if arr.dtype.str not in self._strs:
            raise DecodeError(f"{what}: dtype {arr.dtype} not in {self.dtypes}")
        shape = arr.shape
        if len(shape) != len(self.shape) or any(shape[i] != s for i, s in self._fixed):
            raise DecodeError(f"{what}: shape {shape} does not match {self.shape}")
        check_max_shape(shape, self.max_shape, what)
        if (self.finite or self.rigid) and arr.dtype.kind == "f" and not _all_finite(arr):
            raise DecodeError(f"{what}: contains NaN or infinity")
        if self.rigid:
            bad = rigid_error(arr)
            if bad:
                raise DecodeError(f"{what}: not a rigid transform ({bad})")
        return arr


def rigid_error(arr: np.ndarray) -> str:
    """Why a (..., 4, 4) finite array is not a stack of rigid transforms within ``RIGID_TOL`` ("" if
    it is). A single pose is checked in plain Python: numpy's per-call overhead costs more."""
    if arr.shape == (4, 4):
        return rigid_error16(arr.ravel().tolist())
    if arr.size == 0:
        return ""
    R = arr[..., :3, :3]
    if float(np.abs(R).max()) > 1.0 + RIGID_TOL:
        return "rotation has an entry beyond +-1"
    last = float(np.abs(arr[..., 3, :] - (0.0, 0.0, 0.0, 1.0)).max())
    ortho = float(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max())
    dets = np.linalg.det(R)
    det = float(dets.flat[np.abs(dets - 1.0).argmax()])
    return _rigid_verdict(last, ortho, det)


def rigid_error16(vals: list[float] | tuple[float, ...]) -> str:
    """``rigid_error`` of one finite 4x4 pose given as its 16 values in row order."""
    a, b, c, _, d, e, f, _, g, h, i, _, l0, l1, l2, l3 = vals
    # a rotation's entries lie within +-1: checked first, so that the products below cannot
    # overflow into inf - inf = nan, which compares false with every bound and would pass
    if max(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), abs(g), abs(h), abs(i)) > 1.0 + RIGID_TOL:
        return "rotation has an entry beyond +-1"
    last = max(abs(l0), abs(l1), abs(l2), abs(l3 - 1.0))
    ortho = max(abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0), abs(c * c + f * f + i * i - 1.0),
                abs(a * b + d * e + g * h), abs(a * c + d * f + g * i), abs(b * c + e * f + h * i))  # R^T R - I
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return _rigid_verdict(last, ortho, det)


def _rigid_verdict(last: float, ortho: float, det: float) -> str:
    if last > RIGID_TOL:
        return "last row is not 0 0 0 1"
    if ortho > RIGID_TOL:
        return f"rotation is not orthonormal: |R^T R - I| = {ortho:.2g} > {RIGID_TOL:g}"
    if abs(det - 1.0) > RIGID_TOL:
        return f"rotation determinant is {det:.6g}, not +1"
    return ""


def _all_finite(arr: np.ndarray) -> bool:
    """True if no element is NaN or infinite. For small arrays (poses) the flags are read as bytes:
    ``np.isfinite(a).all()`` costs ~2 us there, nearly all of it the reduction's overhead."""
    if arr.size <= 256:
        return b"\x00" not in np.isfinite(arr).tobytes()
    return bool(np.isfinite(arr).all())


def array(dtypes: str | tuple[str, ...], shape: tuple[Optional[int], ...], *, optional: bool = False,
          image: bool = False, codec_field: str = "", finite: bool = False, max_shape: MaxShape = None,
          rigid: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """Declare an ndarray field with its allowed dtypes, shape pattern and largest shape."""
    spec = ArraySpec((dtypes,) if isinstance(dtypes, str) else dtypes, shape, image, codec_field, finite,
                     max_shape, rigid)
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
    """A 4x4 float64 rigid transform ``T_a_b``."""
    return array("float64", (4, 4), optional=optional, finite=True, rigid=True)


def camera_image(dtype: str, shape: tuple[Optional[int], ...], codec_field: str, optional: bool = False) -> Any:
    """An image of the camera's size (at most ``CAMERA_MAX_HW``), JPEG/PNG-compressible."""
    return array(dtype, shape, optional=optional, image=True, codec_field=codec_field,
                 max_shape=CAMERA_MAX_HW + (None,) * (len(shape) - 2))


@dataclass(frozen=True)
class Range:
    """The closed interval a number field lies in; ``or_zero``: 0 (= not given) is allowed too."""

    lo: float
    hi: float
    or_zero: bool = False

    def check(self, v: float, what: str) -> None:
        if not (self.lo <= v <= self.hi) and not (self.or_zero and v == 0):
            raise DecodeError(f"{what}: {v!r} is outside {self}")

    def __str__(self) -> str:
        def fmt(x: float) -> str:
            return str(x) if isinstance(x, int) else f"{x:g}"
        return f"{'0 or ' if self.or_zero else ''}{fmt(self.lo)}..{fmt(self.hi)}"


INT64 = Range(INT64_MIN, INT64_MAX)  # every int field at least: msgpack would also carry 2**64 - 1


def _ranged(r: Range, default: Any) -> Any:
    kw: dict[str, Any] = {"metadata": {"range": r}}
    if default is not dataclasses.MISSING:
        kw["default"] = default
    return field(**kw)


def number(lo: float, hi: float, *, or_zero: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """Declare a float field within ``lo..hi`` (and 0 if ``or_zero``); finite in any case."""
    return _ranged(Range(lo, hi, or_zero), default)


def integer(lo: int = INT64_MIN, hi: int = INT64_MAX, *, default: Any = dataclasses.MISSING) -> Any:
    """Declare an int field within ``lo..hi``."""
    return _ranged(Range(lo, hi), default)


def stamp(default: Any = dataclasses.MISSING) -> Any:
    """A ``time.time_ns()`` stamp: non-negative int64 (0: not given). How far from the receiver's
    clock it may be is the receiver's to judge (``stamp_is_fresh``): offline data has old stamps."""
    return integer(0, INT64_MAX, default=default)


def count(default: Any = dataclasses.MISSING) -> Any:
    """A sequence number, epoch or count: non-negative int64."""
    return integer(0, INT64_MAX, default=default)


def stamp_is_fresh(stamp_ns: int, now_ns: int, max_age_s: float, clock_offset_s: float = CLOCK_OFFSET_S) -> bool:
    """True if ``stamp_ns`` lies within ``max_age_s`` before the receiver's ``now_ns`` and at most
    ``clock_offset_s`` after it (hosts' clocks differ by that much at most). A stamp from further in
    the future is a broken clock or a forged message, never fresh: it would otherwise stay fresh
    for as long as it is ahead."""
    return -clock_offset_s * 1e9 <= now_ns - stamp_ns <= max_age_s * 1e9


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
    def to_obj(self, tail: Tail | None = None, what: str | None = None) -> dict[str, Any]:
        """The field map of this message. Array bytes go to ``tail`` when given and large;
        without one every array is inline (a plain msgpack map, e.g. for tests and tools).
        Every field is checked first as decoding checks it (``EncodeError``)."""
        what = what or self.SCHEMA
        plan = _plan(type(self))
        self._check_encodable(plan, what)
        out: dict[str, Any] = {}
        for name, kind, spec, _ in plan.encoders:
            v = getattr(self, name)
            if v is None or kind == _PLAIN:
                out[name] = v
            elif kind == _ARRAY:
                small = spec.small  # type: ignore[union-attr]
                if small is not None and type(v) is np.ndarray and v.dtype.str == small[0] and v.shape == small[1]:
                    out[name] = {"dtype": small[0], "shape": list(small[1]), "data": v.tobytes()}  # always inline
                else:
                    out[name] = encode_array(v, tail)
            elif kind == _IMAGE:
                out[name] = encode_image(v, getattr(self, spec.codec_field) if spec.codec_field else "raw", tail=tail)
            elif kind == _MESSAGE:
                out[name] = v.to_obj(tail, f"{what}.{name}")
            else:  # a list of messages
                out[name] = [x.to_obj(tail, f"{what}.{name}[{i}]") for i, x in enumerate(v)]
        return out

    def _check_encodable(self, plan: "_Plan", what: str) -> None:
        """Raise ``EncodeError`` if a decoder would refuse this message: field values (type,
        range, finiteness, array dtype, shape and rigidity), then the cross-field rules of
        ``__post_init__`` again (a field may have been changed since construction)."""
        try:
            for name, _, _, check in plan.encoders:
                v = getattr(self, name)
                if v is None:
                    if name not in plan.nullable:
                        raise DecodeError(f"{what}.{name}: must not be null")
                elif check is not None:
                    check(v, f"{what}.{name}")
            post = getattr(self, "__post_init__", None)
            if post is not None:
                post()
        except DecodeError as exc:
            raise EncodeError(str(exc)) from None
        except (TypeError, ValueError, OverflowError) as exc:
            raise EncodeError(f"{what}: {exc}") from None

    def encode(self) -> bytes:
        """The payload: the msgpack map (schema, v, fields), then the tail of large arrays.
        The class's compiled fast path writes it; a value it does not take as it is goes the
        generic way (``to_obj``), which raises the ``EncodeError`` of a bad one."""
        plan = _plan(type(self))
        if plan.fast_enc is not None:
            tail = Tail()
            obj = plan.fast_enc(self, tail, plan.head)
            if obj is not None:
                return tail.join(packb(obj))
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
        fast = _plan(cls).fast_dec
        msg = fast(obj, tail) if fast is not None else None
        if msg is None:  # not in the exact form the fast path takes: the generic one decides, and says why
            if tail is not None:
                tail.claims.clear()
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
Checker = Callable[[Any, str], None]  # (value, message path and field): raises DecodeError


@dataclass(frozen=True)
class _Plan:
    """What encoding and decoding do with each field of one class, worked out once."""

    encoders: tuple[tuple[str, str, Optional[ArraySpec], Optional[Checker]], ...]  # (name, kind, spec, check)
    decoders: tuple[tuple[str, Decoder, bool, bool], ...]        # (name, decode, nullable, required)
    nullable: frozenset[str] = frozenset()
    # the class's straight-line fast paths (``common/compiled_codec.py``); None answers: generic
    fast_enc: Optional[FastEncoder] = None
    fast_dec: Optional[FastDecoder] = None
    head: dict = field(default_factory=dict)  # {"schema", "v"}: what a payload's map starts with


_PLANS: dict[type, _Plan] = {}


def _plan(cls: type) -> _Plan:
    plan = _PLANS.get(cls)
    if plan is None:
        plan = _PLANS[cls] = _compile(cls)
    return plan


def _no_fast(*args: Any) -> None:
    """The fast path of a class that has none: always the generic way."""
    return None


def _fast_of(cls: type) -> tuple[FastEncoder, FastDecoder]:
    """A nested class's fast encoder and decoder, for the generated code of the class holding it."""
    plan = _plan(cls)
    return plan.fast_enc or _no_fast, plan.fast_dec or _no_fast


def _compile(cls: type) -> _Plan:
    """The plan of ``cls``; a field type that cannot travel is a bug in the class (``TypeError``)."""
    hints = typing.get_type_hints(cls)
    encoders, decoders, nullables, infos = [], [], set(), []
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
        check, decode = _checker(f, hint, spec, kind), _decoder(cls, f, hint, spec)
        encoders.append((f.name, kind, spec, check))
        decoders.append((f.name, decode, nullable, required))
        if nullable:
            nullables.add(f.name)
        nested = hint if kind == _MESSAGE else typing.get_args(hint)[0] if kind == _MESSAGES else None
        infos.append(FieldInfo(f.name, kind, hint, nullable, _range_of(f, hint) if hint in (int, float) else None,
                               f.metadata.get("choices"), spec, check, decode, nested))
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    positional = all(f.init and not f.kw_only for f in fields)  # the generated decoder calls cls(v0, v1, ...)
    fast_enc, fast_dec = build_fast(cls, infos, _fast_of, RIGID_TOL)
    return _Plan(tuple(encoders), tuple(decoders), frozenset(nullables), fast_enc,
                 fast_dec if positional else None, {"schema": cls.SCHEMA, "v": cls.VERSION})  # type: ignore[attr-defined]


def _range_of(f: dataclasses.Field, hint: Any) -> Range | None:
    """A number field's range: its declared one, else int64 for ints (floats: finite only)."""
    return f.metadata.get("range") or (INT64 if hint is int else None)


def _checker(f: dataclasses.Field, hint: Any, spec: ArraySpec | None, kind: str) -> Checker | None:
    """What encoding checks of one (non-null) field value: what its decoder checks, on the Python
    value (numpy float64 scalars are floats here, as msgpack packs them). Nested messages check
    themselves in ``to_obj``."""
    if spec is not None:
        def check_array(v: Any, what: str) -> None:
            a = np.asarray(v)
            if a.dtype.byteorder == ">":  # encode_array sends it little-endian
                a = a.astype(a.dtype.newbyteorder("<"))
            spec.check(a, what)
        if spec.small is None:
            return check_array
        dstr, shape = spec.small[0], spec.small[1]

        def check_small(v: Any, what: str) -> None:
            if type(v) is np.ndarray and v.dtype.str == dstr and v.shape == shape:
                spec.check_values(v.ravel().tolist(), what)
            else:  # a list, another dtype or shape: the general check (and its error)
                check_array(v, what)
        return check_small
    if kind in (_MESSAGE, _MESSAGES):
        return None
    if hint is bool:
        def check_bool(v: Any, what: str) -> None:
            if not isinstance(v, bool):
                raise DecodeError(f"{what}: expected a bool, got {type(v).__name__}")
        return check_bool
    if hint in (int, float):
        rng = _range_of(f, hint)
        ok = (int,) if hint is int else (int, float)

        def check_number(v: Any, what: str) -> None:
            if not isinstance(v, ok) or isinstance(v, bool):
                raise DecodeError(f"{what}: expected {hint.__name__}, got {type(v).__name__}")
            if hint is float and not math.isfinite(v):
                raise DecodeError(f"{what}: must be finite")
            if rng is not None:
                rng.check(v, what)
        return check_number
    if hint is str:
        choices = f.metadata.get("choices")

        def check_str(v: Any, what: str) -> None:
            if not isinstance(v, str):
                raise DecodeError(f"{what}: expected a string, got {type(v).__name__}")
            if choices and v not in choices:
                raise DecodeError(f"{what}: {v!r} is not one of {', '.join(choices)}")
        return check_str
    if typing.get_origin(hint) is list:
        (item,) = typing.get_args(hint)
        ok_items = (int, float) if item is float else (item,)

        def check_list(v: Any, what: str) -> None:
            if not isinstance(v, (list, tuple)):  # msgpack packs a tuple as the list it decodes to
                raise DecodeError(f"{what}: expected a list, got {type(v).__name__}")
            for i, x in enumerate(v):
                if not isinstance(x, ok_items) or (item is not bool and isinstance(x, bool)):
                    raise DecodeError(f"{what}[{i}]: expected {item.__name__}, got {type(x).__name__}")
                if item is float and not math.isfinite(x):
                    raise DecodeError(f"{what}[{i}]: must be finite")
                if item is int and not INT64_MIN <= x <= INT64_MAX:
                    raise DecodeError(f"{what}[{i}]: {x} is outside int64")
        return check_list
    if hint is dict or typing.get_origin(hint) is dict:
        def check_dict(v: Any, what: str) -> None:
            if not isinstance(v, dict) or not _plain(v, tuples=True):
                raise DecodeError(f"{what}: expected a map of plain values")
        return check_dict
    return None


def _decoder(cls: type, f: dataclasses.Field, hint: Any, spec: ArraySpec | None) -> Decoder:
    """A function that checks and converts one (non-null) field value."""
    if spec is not None:
        decode_arr = decode_image if spec.image else decode_array
        check, max_shape = spec.check, spec.max_shape

        def dec_array(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            where = f"{what}.{name}"
            return check(decode_arr(v, where, tail, max_shape), where)
        if spec.small is None:
            return dec_array
        dstr, shape, nbytes, fmt = spec.small
        dims, dt, unpack = list(shape), np.dtype(dstr), struct.Struct(fmt).unpack

        def dec_small(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            # the exact inline map an encoder writes for this field; anything else (out of band,
            # extra keys, other dtype or shape) takes the general path and gets its error
            if type(v) is dict and len(v) == 3 and v.get("shape") == dims and v.get("dtype") == dstr:
                data = v["data"] if "data" in v else None
                if type(data) is bytes and len(data) == nbytes:
                    spec.check_values(unpack(data), f"{what}.{name}")
                    return np.frombuffer(data, dt).reshape(shape)  # read-only: a view of bytes
            return dec_array(v, what, name, tail)
        return dec_small
    if hint is bool:
        def dec_bool(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not bool:
                raise DecodeError(f"{what}.{name}: expected a bool, got {type(v).__name__}")
            return v
        return dec_bool
    if hint is int:
        int_range = _range_of(f, hint)

        def dec_int(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            if type(v) is not int:  # msgpack gives exact types; a bool is not an int here
                raise DecodeError(f"{what}.{name}: expected an int, got {type(v).__name__}")
            int_range.check(v, f"{what}.{name}")
            return v
        return dec_int
    if hint is float:
        float_range = _range_of(f, hint)

        def dec_float(v: Any, what: str, name: str, tail: Segments | None) -> Any:
            t = type(v)
            if t is not float and t is not int:
                raise DecodeError(f"{what}.{name}: expected a number, got {t.__name__}")
            v = float(v)
            if not math.isfinite(v):
                raise DecodeError(f"{what}.{name}: must be finite")
            if float_range is not None:
                float_range.check(v, f"{what}.{name}")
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
                if item is int and not INT64_MIN <= x <= INT64_MAX:
                    raise DecodeError(f"{what}.{name}[{i}]: {x} is outside int64")
            if item is float:
                out = [float(x) for x in v]
                if not all(map(math.isfinite, out)):
                    raise DecodeError(f"{what}.{name}: must be finite")
                return out
            return v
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


def _plain(v: Any, depth: int = 0, tuples: bool = False) -> bool:
    """True if ``v`` is built only of msgpack scalars, lists and str-keyed maps (``tuples``: or
    tuples, which msgpack packs as lists: what a sender may hold)."""
    if depth > 8:
        return False
    if isinstance(v, _SCALARS):
        return True
    if isinstance(v, list) or (tuples and isinstance(v, tuple)):
        return all(_plain(x, depth + 1, tuples) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _plain(x, depth + 1, tuples) for k, x in v.items())
    return False


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------
@dataclass
class Intrinsics(Message):
    """Pinhole intrinsics of the depth image (the RGB image is registered to it)."""

    fx: float = number(1e-3, 1e6)
    fy: float = number(1e-3, 1e6)
    cx: float = number(-1e6, 1e6)
    cy: float = number(-1e6, 1e6)
    width: int = integer(1, 65535)
    height: int = integer(1, 65535)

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

    seq: int = count()
    stamp_ns: int = stamp()
    intrinsics: Intrinsics = field()
    depth_scale: float = number(*DEPTH_SCALE_RANGE)
    depth: np.ndarray = camera_image("uint16", (None, None), "depth_codec")
    rgb: Optional[np.ndarray] = camera_image("uint8", (None, None, 3), "rgb_codec", optional=True)
    T_body_camera: np.ndarray = field(default_factory=lambda: np.eye(4), metadata={
        "array": ArraySpec(("float64",), (4, 4), finite=True, rigid=True)})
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

    seq: int = count()
    stamp_ns: int = stamp()
    T_world_camera: np.ndarray = pose_field()
    state: str = choice(*TRACKING_STATES, default="ok")
    inliers: int = count(default=0)
    residual: float = 0.0  # robust residual, m; -1: not measured (a lost frame)
    latency_ms: float = 0.0  # any sign: stamped on one host, measured on another
    epoch: int = count(default=0)


@dataclass
class Trajectory(Message):
    """Corrected keyframe poses after a loop closure (``slam/trajectory``)."""

    stamp_ns: int = stamp()
    epoch: int = count()
    seqs: np.ndarray = array("int64", (None,))
    poses: np.ndarray = array("float64", (None, 4, 4), finite=True, rigid=True)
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
MAP_RESOLUTION_RANGE = (1e-4, 10.0)  # voxel edge, metres: the mapper uses millimetres to centimetres


@dataclass
class Labels(Message):
    """The segmenter contract (``semantics/labels``): class index per pixel (255 = none) and confidence."""

    seq: int = count()
    stamp_ns: int = stamp()
    classes: list[str] = field()
    index: np.ndarray = camera_image("uint8", (None, None), "index_codec")
    confidence: np.ndarray = array(("float32", "float16"), (None, None), max_shape=CAMERA_MAX_HW)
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
class _Voxels:
    """The voxels of a map at (epoch, seq), shared by ``MapDelta`` and ``MapSnapshot`` (not a
    message itself): ``keys`` are integer octree keys (voxel indices, centre at
    ``(key + 0.5) * resolution``), ``logodds`` one row per key over ``classes`` (free is the
    reference class at 0)."""

    epoch: int = count()
    seq: int = count()
    stamp_ns: int = stamp()
    resolution: float = number(*MAP_RESOLUTION_RANGE)
    classes: list[str] = field()
    keys: np.ndarray = array("int32", (None, 3))
    logodds: np.ndarray = array(("float32", "float16"), (None, None), finite=True)

    def __post_init__(self) -> None:
        if self.resolution <= 0:
            raise ValueError("resolution must be > 0")
        if self.logodds.shape != (len(self.keys), len(self.classes)):
            raise ValueError(f"logodds {self.logodds.shape} for {len(self.keys)} keys and {len(self.classes)} classes")


@dataclass
class MapDelta(_Voxels, Message):
    """Changed voxels with their full new state (``map/delta``); idempotent to apply.

    ``full`` marks the first message of an epoch, which carries the whole map.
    """

    removed: Optional[np.ndarray] = array("int32", (None, 3), optional=True)
    full: bool = False
    frame_seq: int = integer(-1, INT64_MAX, default=-1)  # -1: not from one frame (a full map)


@dataclass
class MapSnapshot(_Voxels, Message):
    """The whole map at (epoch, seq): the reply of the ``map/snapshot`` queryable."""


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------
PRIMITIVES = ("UP", "DOWN", "LEFT", "RIGHT", "STOP")
ACTION_STATES = ("accepted", "running", "done", "failed", "rejected")
MAX_CLIMB_M = 1.0            # UP/DOWN magnitude: far beyond one step (the bridge caps a motion at seconds)
MAX_TURN_RAD = 2 * math.pi   # LEFT/RIGHT (and any) magnitude: at most one turn round the stem
# A turn's stem radius: 1 mm (below the planner's thinnest, 3.5 mm) .. 1 m; 0 = the nominal stem.
# 5e-324 would make the bridge's turn rate (surface speed / radius) infinite.
RADIUS_RANGE = (1e-3, 1.0)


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
    magnitude: float = number(0.0, MAX_TURN_RAD, default=0.0)
    duration_s: float = number(0.0, 60.0, default=0.3)
    deadline_ns: int = stamp(default=0)
    radius_m: float = number(*RADIUS_RANGE, or_zero=True, default=0.0)
    stamp_ns: int = stamp(default=0)
    source: str = ""

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("action id must not be empty")
        if not (0.0 <= self.duration_s <= 60.0):
            raise ValueError("duration_s must be within 0..60 s")
        if self.magnitude < 0:
            raise ValueError("magnitude must be >= 0 (the primitive gives the direction)")
        if self.primitive in ("UP", "DOWN") and self.magnitude > MAX_CLIMB_M:
            raise ValueError(f"magnitude of {self.primitive} must be at most {MAX_CLIMB_M:g} m")
        if self.radius_m != 0 and not (RADIUS_RANGE[0] <= self.radius_m <= RADIUS_RANGE[1]):
            raise ValueError(f"radius_m must be 0 (the bridge's nominal stem) or within "
                             f"{RADIUS_RANGE[0]:g}..{RADIUS_RANGE[1]:g} m")


@dataclass
class ActionStatus(Message):
    """Lifecycle of an action (``cmd/status``).

    ``duration_s`` (``running``): how long the motion runs as the bridge timed it, which is longer
    than the action's ``duration_s`` when its magnitude needs more than full effort (0: not given).
    """

    id: str
    state: str = choice(*ACTION_STATES)
    reason: str = ""
    stamp_ns: int = stamp(default=0)
    duration_s: float = number(0.0, 3600.0, default=0.0)


@dataclass
class EStop(Message):
    """Emergency stop (``cmd/estop``): engaged stops the motors at once; released re-arms."""

    engaged: bool
    reason: str = ""
    stamp_ns: int = stamp(default=0)
    source: str = ""


# ---------------------------------------------------------------------------------------------
# Planner
# ---------------------------------------------------------------------------------------------
@dataclass
class Goal(Message):
    """A state goal (a point, optionally normal and heading), a visibility goal (a target to see)
    or an inspection goal (see the stem and leaf-underside surface inside ``region``, or the whole
    plant, until ``coverage`` of it is seen or ``budget_s`` passed; 0: the planner's defaults).
    ``point`` is unused (zeros) for an inspection and a cancel."""

    id: str
    kind: str = choice("state", "visibility", "cancel", "inspect")
    point: np.ndarray = array("float64", (3,), finite=True)
    normal: Optional[np.ndarray] = array("float64", (3,), optional=True, finite=True)
    heading: Optional[np.ndarray] = array("float64", (3,), optional=True, finite=True)
    stamp_ns: int = stamp(default=0)
    region: Optional[np.ndarray] = array("float64", (6,), optional=True, finite=True)
    """Inspection box xmin, ymin, zmin, xmax, ymax, zmax (world, metres); None: the whole plant."""
    coverage: float = number(0.0, 1.0, default=0.0)
    budget_s: float = number(0.0, 1e6, default=0.0)

    def __post_init__(self) -> None:
        if self.region is not None:
            if self.kind != "inspect":
                raise ValueError(f"a region belongs to an inspect goal, not to a {self.kind} goal")
            r = np.asarray(self.region, float)
            if not np.all(r[:3] < r[3:]):
                raise ValueError(f"inspection region must have min < max on every axis, got min "
                                 f"{r[:3].tolist()} max {r[3:].tolist()}")


@dataclass
class Plan(Message):
    """The current plan (``planner/plan``): states along the path and the primitives between them."""

    goal_id: str
    stamp_ns: int = stamp()
    path: np.ndarray = array("float64", (None, 3), finite=True)
    normals: np.ndarray = array("float64", (None, 3), finite=True)
    headings: np.ndarray = array("float64", (None, 3), finite=True)
    primitives: list[str] = field(default_factory=list)
    expansions: int = count(default=0)
    planning_ms: float = number(0.0, 1e9, default=0.0)
    map_epoch: int = count(default=0)
    map_seq: int = count(default=0)


PLANNER_STATES = ("idle", "planning", "executing", "waiting", "reached", "unreachable", "stopped")


class PlannerCause(StrEnum):
    """Why the planner is in its state, from a fixed set: consumers (the mission supervisor, the
    bench, the report, the viewer) decide on this, never on the free-text ``reason``."""

    NONE = "none"                     # no goal yet / idle
    PLANNING = "planning"
    EXECUTING = "executing"
    EXPLORING = "exploring"           # moving along the mapped manifold to find goal states / map the goal
    GOAL_REACHED = "goal_reached"
    NOT_YET_MAPPED = "not_yet_mapped" # the goal's stem / a stem point that sees the target is not mapped yet
    NO_GOAL_STATE = "no_goal_state"   # the mapped manifold holds no goal state (and exploring found none)
    START_OFF_MAP = "start_off_map"
    NO_PATH = "no_path"               # goal states exist, none reachable over the mapped manifold
    TRACKING_LOST = "tracking_lost"
    MAP_STALE = "map_stale"
    ACTION_FAILED = "action_failed"
    ESTOP = "estop"
    CANCELLED = "cancelled"
    BUDGET_EXHAUSTED = "budget_exhausted"   # exploration/time budget spent without a goal state
    COVERAGE_REACHED = "coverage_reached"   # an inspection goal saw its target share of the surface


@dataclass
class PlannerStatus(Message):
    """Planner state (``planner/status``) and why it is in it: ``cause`` (a ``PlannerCause``
    value) is what to act on; ``reason`` is human text for logs only."""

    state: str = choice(*PLANNER_STATES)
    reason: str = ""
    cause: str = choice(*(c.value for c in PlannerCause), default="none")
    goal_id: str = ""
    step: int = count(default=0)
    stamp_ns: int = stamp(default=0)


# ---------------------------------------------------------------------------------------------
# Robot telemetry
# ---------------------------------------------------------------------------------------------
@dataclass
class TofReading(Message):
    """One VL6180X reading (``robot/tof``). ``distance_m`` is NaN-free; ``valid`` false when out of range."""

    stamp_ns: int = stamp()
    distance_m: float = number(0.0, 10.0)
    valid: bool = True
    nano_ms: int = 0


@dataclass
class RobotState(Message):
    """Motor commands, PID state and link state (``robot/state``)."""

    stamp_ns: int = stamp()
    connected: bool = field()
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
    yaw_rate_rad_s: float = number(0.0, 1e3, default=0.0)
    """Turn rate round the stem at full yaw command for the latest motion (the bridge's yaw
    surface speed over the action's ``radius_m``): what integrates ``yaw`` into an angle.
    0 = not given (a bridge before this field): the nominal rate."""


@dataclass
class ServiceInfo(Message):
    """What a service is and does (``info/<service>``), published periodically for ``stembot status``."""

    name: str
    stamp_ns: int = stamp()
    pid: int = count(default=0)
    host: str = ""
    version: str = ""
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    started_ns: int = stamp(default=0)


# ---------------------------------------------------------------------------------------------
# Pests (issue 25): the detector contract and the fused pest map
# ---------------------------------------------------------------------------------------------
PEST_CLASSES = ["aphid", "whitefly", "beetle", "caterpillar"]  # the simulator's kinds (sim/pests.py)


@dataclass
class Detection(Message):
    """One object found in an image: ``box`` (x0, y0, x1, y1 pixels; x1, y1 exclusive), its class
    name, a confidence, and the median depth of its pixels (0: no valid depth there)."""

    label: str
    box: np.ndarray = array("float64", (4,), finite=True)
    confidence: float = number(0.0, 1.0)
    depth_m: float = number(0.0, 100.0, default=0.0)
    size_m: float = number(0.0, 10.0, default=0.0)  # the group's extent from box and depth; 0 unknown

    def __post_init__(self) -> None:
        b = np.asarray(self.box)
        if b.shape == (4,) and not (b[0] <= b[2] and b[1] <= b[3]):
            raise ValueError(f"box {b.tolist()} needs x0 <= x1 and y0 <= y1")


@dataclass
class Detections(Message):
    """The detector contract (``semantics/detections``): the objects found in one frame, with the
    frame's seq and capture stamp and the intrinsics that turn a box and its depth into a ray."""

    seq: int = count()
    stamp_ns: int = stamp()
    intrinsics: Intrinsics = field()
    classes: list[str] = field()
    detections: list[Detection] = field(default_factory=list)
    backend: str = ""

    def __post_init__(self) -> None:
        k = self.intrinsics
        for i, d in enumerate(self.detections):
            if d.label not in self.classes:
                raise ValueError(f"detections[{i}].label {d.label!r} is not in classes")
            b = np.asarray(d.box)
            if b.shape == (4,) and (b.min() < 0 or b[2] > k.width or b[3] > k.height):
                raise ValueError(f"detections[{i}].box {b.tolist()} lies outside the {k.width}x{k.height} image")


@dataclass
class PestEstimate(Message):
    """One pest (a colony, a beetle, a caterpillar) in the world: fused from every view of it."""

    id: int = count()
    label: str = field()
    position: np.ndarray = array("float64", (3,), finite=True)
    confidence: float = number(0.0, 1.0)
    sigma_m: float = number(0.0, 10.0, default=0.0)  # position uncertainty (1 sigma)
    size_m: float = number(0.0, 10.0, default=0.0)
    views: int = count(default=0)
    first_seq: int = count(default=0)
    last_seq: int = count(default=0)


@dataclass
class Pests(Message):
    """The fused pest map (``semantics/pests``): one estimate per pest however often it was seen."""

    stamp_ns: int = stamp()
    frame_seq: int = count(default=0)  # the newest frame fused
    classes: list[str] = field(default_factory=lambda: list(PEST_CLASSES))
    pests: list[PestEstimate] = field(default_factory=list)
    epoch: int = count(default=0)

    def __post_init__(self) -> None:
        for i, e in enumerate(self.pests):
            if e.label not in self.classes:
                raise ValueError(f"pests[{i}].label {e.label!r} is not in classes")
