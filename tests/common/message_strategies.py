"""Hypothesis strategies for every message type, built from the dataclass fields themselves.

``messages(cls)`` reads the fields of ``cls``: an ``ArraySpec`` gives dtype and shape pattern (free
dimensions are shared within one message, so arrays of one message agree in size), ``choices``
metadata gives the allowed strings (image codec fields included, so JPEG and PNG are drawn like any
other value), ``range`` metadata bounds numbers (``number``, ``stamp``, ...), a rigid ``ArraySpec``
gives rotations with translations, type hints give the rest, nested messages recurse. A new message type is therefore
covered without touching this file. Cross-field rules that live in a ``__post_init__`` (depth size
equals the intrinsics, class index within the class list) are met by the few repairs in ``REPAIRS``;
a draw that still does not construct is rejected, and a type that rejects too often fails the
Hypothesis health check: that is the signal to add a repair for it here.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Callable

import cv2
import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from scipy.spatial.transform import Rotation

from common.messages import MAX_CLIMB_M, REGISTRY, ArraySpec, Message, Range

INT64 = st.integers(-(2**63), 2**63 - 1)
FLOATS = st.floats(allow_nan=False, allow_infinity=False)
TEXT = st.text(max_size=12)
_LEAF = st.none() | st.booleans() | INT64 | FLOATS | TEXT | st.binary(max_size=8)
# nested only two levels deep: decoding refuses deeper maps (``_plain``), on purpose
PLAIN = _LEAF | st.lists(_LEAF, max_size=3) | st.dictionaries(TEXT, _LEAF | st.lists(_LEAF, max_size=3), max_size=3)


def _elements(dtype: np.dtype, finite: bool):
    if dtype.kind == "f":
        return st.floats(width=dtype.itemsize * 8, allow_nan=not finite, allow_infinity=not finite)
    return None  # hypothesis' default covers the whole integer range


def smooth_rgb(h: int, w: int, base: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """An image JPEG can reproduce closely: one colour plus a gentle bilinear gradient
    (corner offsets of at most +-16; none below 8 px), since 4:2:0 chroma subsampling and 8x8
    blocks smear sharp colour edges."""
    c = np.clip(base.astype(np.float32) + corners, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(cv2.resize(c, (w, h), interpolation=cv2.INTER_LINEAR))


def codec_of(msg: Message, spec: ArraySpec) -> str:
    return getattr(msg, spec.codec_field) if spec.codec_field else "raw"


@st.composite
def rigid(draw, lead: tuple[int, ...] = ()) -> np.ndarray:
    """Rigid 4x4 transforms (``lead`` + (4, 4)): a rotation from a drawn quaternion, a translation."""
    n = int(np.prod(lead)) if lead else 1
    q = draw(hnp.arrays(np.float64, (n, 4), elements=st.floats(-1, 1)))
    q[np.linalg.norm(q, axis=1) < 1e-3] = (0.0, 0.0, 0.0, 1.0)
    t = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-1e3, 1e3)))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = t
    return T.reshape(lead + (4, 4))


def _number(hint: Any, rng: Range | None):
    if hint is int:
        return st.integers(int(rng.lo), int(rng.hi)) if rng is not None else INT64
    if rng is None:
        return FLOATS
    inner = st.floats(rng.lo, rng.hi)
    return st.just(0.0) | inner if rng.or_zero else inner


@st.composite
def _array(draw, spec: ArraySpec, dims: tuple[int, int], codec: str) -> np.ndarray:
    dtype = np.dtype(draw(st.sampled_from(spec.dtypes)))
    shape = tuple(dims[min(i, 1)] if s is None else s for i, s in enumerate(spec.shape))
    if spec.rigid:
        return draw(rigid(shape[:-2]))
    if codec in ("jpeg", "png"):
        assume(all(d > 0 for d in shape))
    if codec == "jpeg":
        base = draw(hnp.arrays(np.uint8, (3,)))
        corners = draw(hnp.arrays(np.int8, (2, 2, 3), elements=st.integers(-16, 16)))
        if min(shape[0], shape[1]) < 8:  # below one 8x8 JPEG block a gradient is a sharp edge
            corners[:] = 0
        return smooth_rgb(shape[0], shape[1], base, corners)
    return draw(hnp.arrays(dtype, shape, elements=_elements(dtype, spec.finite)))


@st.composite
def _value(draw, hint: Any, f: dataclasses.Field, dims: tuple[int, int], chosen: dict[str, Any]) -> Any:
    origin = typing.get_origin(hint)
    optional = bool(f.metadata.get("optional"))
    if origin is typing.Union or type(hint).__name__ == "UnionType":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = True
        hint, origin = args[0], typing.get_origin(args[0])
    if optional and draw(st.integers(0, 3)) == 0:
        return None
    spec: ArraySpec | None = f.metadata.get("array")
    if spec is not None:
        return draw(_array(spec, dims, chosen.get(spec.codec_field, "raw")))
    choices = f.metadata.get("choices")
    if choices:
        return draw(st.sampled_from(choices))
    if hint is bool:
        return draw(st.booleans())
    if hint in (int, float):
        return draw(_number(hint, f.metadata.get("range")))
    if hint is str:
        return draw(TEXT)
    if origin is list:
        (item,) = typing.get_args(hint)
        if isinstance(item, type) and issubclass(item, Message):
            return draw(st.lists(messages(item), max_size=2))
        return draw(st.lists({str: TEXT, float: FLOATS, int: INT64, bool: st.booleans()}[item], max_size=4))
    if origin is dict or hint is dict:
        return draw(st.dictionaries(TEXT, PLAIN, max_size=4))
    if isinstance(hint, type) and issubclass(hint, Message):
        return draw(messages(hint))
    raise AssertionError(f"no strategy for field {f.name}: {hint!r}; extend message_strategies")


# -- repairs of cross-field rules (each takes the drawn kwargs and a draw function) -------------
def _positive(draw) -> float:
    return draw(st.floats(1e-3, 1e6))


def _intrinsics(kw: dict, draw, dims) -> None:
    for k in ("fx", "fy"):
        kw[k] = _positive(draw)
    kw["width"], kw["height"] = draw(st.integers(1, 4096)), draw(st.integers(1, 4096))


def _frame(kw: dict, draw, dims) -> None:
    h, w = kw["depth"].shape
    assume(h > 0 and w > 0)
    kw["intrinsics"] = dataclasses.replace(kw["intrinsics"], width=w, height=h)


def _labels(kw: dict, draw, dims) -> None:
    kw["classes"] = kw["classes"][:254]
    idx = kw["index"]
    kw["index"] = np.where(idx < len(kw["classes"]), idx, 255).astype(np.uint8)


def _map(kw: dict, draw, dims) -> None:
    n, c = kw["logodds"].shape
    kw["keys"] = kw["keys"][:n]
    kw["classes"] = (list(kw["classes"]) + [f"c{i}" for i in range(c)])[:c]


def _action(kw: dict, draw, dims) -> None:
    kw["id"] = kw["id"] or "a"
    if kw["primitive"] in ("UP", "DOWN"):
        kw["magnitude"] = min(kw["magnitude"], MAX_CLIMB_M)


def _detection(kw: dict, draw, dims) -> None:
    b = np.asarray(kw["box"], np.float64)
    kw["box"] = np.array([min(b[0], b[2]), min(b[1], b[3]), max(b[0], b[2]), max(b[1], b[3])])


def _detections(kw: dict, draw, dims) -> None:
    """Every label among the classes, every box inside the image (the Detections rules)."""
    k = kw["intrinsics"]
    kw["classes"] = list(kw["classes"]) + [d.label for d in kw["detections"] if d.label not in kw["classes"]]
    kw["detections"] = [dataclasses.replace(d, box=np.clip(d.box, 0, [k.width, k.height] * 2).astype(np.float64))
                        for d in kw["detections"]]


def _pests(kw: dict, draw, dims) -> None:
    kw["classes"] = list(kw["classes"]) + [e.label for e in kw["pests"] if e.label not in kw["classes"]]


REPAIRS: dict[str, Callable[[dict, Any, tuple[int, int]], None]] = {
    "Intrinsics": _intrinsics, "Frame": _frame, "Labels": _labels, "MapDelta": _map,
    "MapSnapshot": _map, "Action": _action, "Detection": _detection, "Detections": _detections,
    "Pests": _pests,
}


@st.composite
def messages(draw, cls: type[Message], max_dim: int = 6) -> Message:
    """A valid instance of ``cls`` with every field drawn."""
    dims = (draw(st.integers(0, max_dim)), draw(st.integers(1, max_dim)))
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    kw: dict[str, Any] = {}
    # choices first, so an image field knows its codec when it is drawn
    for f in sorted(fields, key=lambda f: "choices" not in f.metadata):
        kw[f.name] = draw(_value(hints[f.name], f, dims, kw))
    if cls.__name__ in REPAIRS:
        REPAIRS[cls.__name__](kw, draw, dims)
    try:
        return cls(**kw)
    except (ValueError, TypeError):
        assume(False)
        raise  # unreachable


any_message = st.sampled_from(sorted(REGISTRY)).flatmap(lambda name: messages(REGISTRY[name]))


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """Field-by-field equality; arrays bit-exact except JPEG images, which must be close."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, Message):
        for f in dataclasses.fields(a):  # type: ignore[arg-type]
            va, vb = getattr(a, f.name), getattr(b, f.name)
            spec = f.metadata.get("array")
            if spec is not None and va is not None and codec_of(a, spec) == "jpeg":
                assert vb.shape == va.shape and vb.dtype == va.dtype, f"{where}.{f.name}"
                err = np.abs(va.astype(int) - vb.astype(int))
                assert err.mean() <= 4.0 and err.max() <= 40, f"{where}.{f.name}: JPEG error {err.mean():.2f}/{err.max()}"
            else:
                assert_same(va, vb, f"{where}.{f.name}")
    elif isinstance(a, list) and any(isinstance(x, Message) for x in a):  # a list of messages
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def forge(msg: Message, **fields: Any) -> bytes:
    """The payload of ``msg`` with ``fields`` replaced as they are (arrays inline), past the
    sender's checks: what a careless or hostile client could put on the bus."""
    from common.codec import encode_array, packb, unpackb

    obj = unpackb(packb({"schema": msg.SCHEMA, "v": msg.VERSION, **msg.to_obj()}), "forge")
    for name, v in fields.items():
        obj[name] = encode_array(v) if isinstance(v, np.ndarray) else v
    return packb(obj)


def has_jpeg(msg: Message) -> bool:
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        spec = f.metadata.get("array")
        if spec is not None and v is not None and codec_of(msg, spec) == "jpeg":
            return True
        if isinstance(v, Message) and has_jpeg(v):
            return True
    return False
