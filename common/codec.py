"""Low-level payload codec: a msgpack map, then the raw bytes of large arrays, with strict checks.

A payload is one msgpack map (``schema``, ``v``, then one entry per field), optionally followed by
a *tail* that holds the bytes of large arrays and compressed images out of band, so that neither
encoding nor decoding copies them through msgpack (msgpack copies a ``bin`` into its buffer when
packing and into a new ``bytes`` object when unpacking: ~0.5 ms per 1.5 MB RGB-D frame).

An array is ``{"dtype": "<u2", "shape": [h, w], "data": bytes}`` when small (< ``INLINE_MAX``
bytes) and ``{"dtype": "<u2", "shape": [h, w], "at": [offset, nbytes]}`` otherwise; a compressed
image is the same with ``"codec": "jpeg" | "png"`` added (JPEG for RGB, PNG for 16-bit depth and
label images, lossless). ``offset`` counts from the start of the tail, which begins at the first
multiple of ``ALIGN`` (8) bytes at or after the end of the map; the bytes between the map and the
tail are zero. Segments follow each other in the order the encoder met them, each starting at the
next multiple of ``ALIGN`` after the previous one ends (zero bytes in between), and the last one
ends the payload. Payload offsets that are multiples of 8 give aligned numpy views (Python's
``bytes`` data is 16-byte aligned), which OpenCV, Open3D and torch want.

Decoding never trusts a length, an offset or a shape: every reference must lie inside the tail;
once the map is decoded, the references, sorted, must tile the tail exactly as above (no overlap,
no gap beyond the alignment padding, no byte unaccounted for); byte counts are checked against
dtype x shape before a view is built. A truncated or forged payload is a ``DecodeError``, never a
crash or a large allocation. Decoded arrays are read-only views of the payload: zero copy.
"""

from __future__ import annotations

import math
import struct
import threading
from typing import Any, Optional

import msgpack
import numpy as np

from common.errors import DecodeError

ALLOWED_DTYPES = {
    "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8", "|b1",
}
DTYPES = {s: np.dtype(s) for s in ALLOWED_DTYPES}  # built once: np.dtype(str) costs ~1 us a call
IMAGE_CODECS = ("raw", "jpeg", "png")
MAX_ELEMENTS = 64 * 1024 * 1024  # no field of ours is larger; refuses forged shapes early
INLINE_MAX = 2048  # arrays of fewer bytes stay inline as msgpack bin: a tail costs more than it saves
ALIGN = 8          # the largest itemsize we carry (float64, int64)
SMALL = 4096       # payloads up to this size are unpacked in one call; larger ones from a prefix
_ZEROS = bytes(ALIGN)
MaxShape = Optional[tuple[Optional[int], ...]]  # the largest size per dimension (None: any)


_PACKERS = threading.local()  # one Packer per thread: building one per message is ~40 % of packing a pose


def packb(obj: dict[str, Any]) -> bytes:
    """One msgpack map, everything inline (what ``Message.to_obj`` gives packs to a valid payload).

    A thread's Packer is reused (``autoreset``: each call returns its own bytes; a failed pack
    resets the buffer), so this costs what ``msgpack.packb`` costs without its Packer."""
    try:
        pack = _PACKERS.pack
    except AttributeError:
        pack = _PACKERS.pack = msgpack.Packer(use_bin_type=True, autoreset=True).pack
    return pack(obj)


def _align(n: int) -> int:
    return -(-n // ALIGN) * ALIGN


def _unpacker_error(what: str, exc: Exception) -> DecodeError:
    return DecodeError(f"{what}: payload is not valid msgpack ({type(exc).__name__}: {exc})")


def _buffer(data: bytes | bytearray | memoryview) -> bytes | bytearray | memoryview:
    """``data`` itself, or a memoryview of it as bytes (so lengths and offsets count bytes)."""
    return data.cast("B") if isinstance(data, memoryview) and data.format != "B" else data


def read_map(data: bytes | bytearray | memoryview, what: str) -> tuple[dict[str, Any], int]:
    """The msgpack map at the start of ``data`` and where it ends, without touching what follows.

    Small payloads are unpacked in one call (a tail after the map comes back as ``ExtraData``),
    large ones first from their first ``SMALL`` bytes (where a frame's map ends), else fed to a
    streaming unpacker a prefix at a time, so a 1.5 MB frame costs the
    map's few hundred bytes, not a copy of its arrays. Limits are the payload's own size, so a
    header that announces gigabytes fails before anything is allocated."""
    data = _buffer(data)
    n = len(data)
    if n == 0:
        raise DecodeError(f"{what}: empty payload")
    if n <= SMALL:
        try:  # unpackb's limits (max_bin_len, ...) default to len(data); raw=False, strict_map_key=True too
            obj, end = msgpack.unpackb(data), n
        except msgpack.ExtraData as extra:
            obj, end = extra.unpacked, n - len(extra.extra)
        except Exception as exc:  # msgpack raises several unrelated types on garbage
            raise _unpacker_error(what, exc) from None
        return _checked_map(obj, end, what)
    view = memoryview(data)
    # the map nearly always ends within the first SMALL bytes: one call, no streaming unpacker.
    # unpackb's own limits (the prefix's length) hold for every item of a map that fits in it;
    # a map that does not fit fails here and the streaming path, with the payload's limits, decides
    try:
        obj = msgpack.unpackb(view[:SMALL])
    except msgpack.ExtraData as extra:
        return _checked_map(extra.unpacked, SMALL - len(extra.extra), what)
    except Exception:  # the map runs on past the prefix, or is bad: the streaming path decides and says why
        pass
    else:  # a map of exactly SMALL bytes
        return _checked_map(obj, SMALL, what)
    up = msgpack.Unpacker(max_buffer_size=n, raw=False, strict_map_key=True, max_bin_len=n, max_str_len=n,
                          max_array_len=n, max_map_len=n, max_ext_len=n)
    fed, chunk = 0, SMALL
    while True:
        nxt = min(n, fed + chunk)
        up.feed(view[fed:nxt])
        fed, chunk = nxt, chunk * 4
        try:
            obj = up.unpack()
            break
        except msgpack.OutOfData:
            if fed >= n:
                raise DecodeError(f"{what}: payload is not valid msgpack (truncated)") from None
        except Exception as exc:
            raise _unpacker_error(what, exc) from None
    end = up.tell()
    return _checked_map(obj, end, what)


def _checked_map(obj: Any, end: int, what: str) -> tuple[dict[str, Any], int]:
    if type(obj) is not dict:
        raise DecodeError(f"{what}: payload is a {type(obj).__name__}, expected a map")
    return obj, end


def unpack_payload(data: bytes | bytearray | memoryview, what: str) -> tuple[dict[str, Any], "Segments | None"]:
    """The map of a payload and, when it has a tail, the ``Segments`` that resolve references to it."""
    data = _buffer(data)
    obj, end = read_map(data, what)
    return obj, (Segments(data, end, what) if end != len(data) else None)


def unpackb(data: bytes | bytearray | memoryview, what: str) -> dict[str, Any]:
    """Unpack a payload that is one msgpack map and nothing else (no tail)."""
    data = _buffer(data)
    obj, end = read_map(data, what)
    if end != len(data):
        raise DecodeError(f"{what}: {len(data) - end} bytes after the map")
    return obj


class Tail:
    """The out-of-band segments of a payload being encoded: ``add`` gives each its reference,
    ``join`` puts map and segments together in one copy."""

    __slots__ = ("parts", "size")

    def __init__(self) -> None:
        self.parts: list[Any] = []
        self.size = 0

    def add(self, buf: memoryview) -> list[int]:
        pad = -self.size % ALIGN
        if pad:
            self.parts.append(_ZEROS[:pad])
            self.size += pad
        ref = [self.size, buf.nbytes]
        self.parts.append(buf)
        self.size += buf.nbytes
        return ref

    def join(self, head: bytes) -> bytes:
        if not self.parts:
            return head
        return b"".join([head, _ZEROS[:-len(head) % ALIGN], *self.parts])


class Segments:
    """The tail of a payload being decoded: checks each reference as a field claims it, then
    (``finish``) that the claims tile the tail exactly."""

    __slots__ = ("data", "start", "size", "claims")

    def __init__(self, data: bytes | bytearray | memoryview, map_end: int, what: str) -> None:
        n = len(data)
        self.data, self.start = data, _align(map_end)
        if n <= self.start or bytes(data[map_end:self.start]) != _ZEROS[:self.start - map_end]:
            raise DecodeError(f"{what}: {n - map_end} bytes after the map are not a tail")
        self.size = n - self.start
        self.claims: list[tuple[int, int, str]] = []

    def take(self, ref: Any, what: str) -> tuple[int, int]:
        """(payload offset, nbytes) of a reference ``[offset, nbytes]``, checked to lie in the tail."""
        if type(ref) is not list or len(ref) != 2:
            raise DecodeError(f"{what}: out-of-band reference must be [offset, nbytes], got {ref!r}")
        off, nbytes = ref
        if type(off) is not int or type(nbytes) is not int:
            raise DecodeError(f"{what}: out-of-band reference must be [offset, nbytes], got {ref!r}")
        if off < 0 or nbytes <= 0 or off + nbytes > self.size:
            raise DecodeError(f"{what}: out-of-band bytes [{off}, {off}+{nbytes}) are not inside the {self.size}-byte tail")
        self.claims.append((off, nbytes, what))
        return self.start + off, nbytes

    def finish(self, what: str) -> None:
        expected = 0
        for off, nbytes, field in sorted(self.claims):
            if off != _align(expected):
                raise DecodeError(f"{field}: out-of-band bytes at {off} overlap or leave a gap (expected {_align(expected)})")
            if off > expected and bytes(self.data[self.start + expected:self.start + off]) != _ZEROS[:off - expected]:
                raise DecodeError(f"{field}: padding before out-of-band bytes at {off} is not zero")
            expected = off + nbytes
        if expected != self.size:
            raise DecodeError(f"{what}: {self.size - expected} bytes of the tail belong to no field")


def encode_array(arr: np.ndarray, tail: Tail | None = None) -> dict[str, Any]:
    """An array map; its bytes go to ``tail`` (out of band) when it has one and they are large."""
    a = np.ascontiguousarray(arr)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    # a byte view, not ``tobytes()``: no copy here; the payload's one join copies it (a memoryview
    # cannot be cast when the array is empty)
    data = memoryview(a).cast("B") if a.ndim and a.size else a.tobytes()
    if tail is not None and a.nbytes >= INLINE_MAX:
        return {"dtype": a.dtype.str, "shape": list(a.shape), "at": tail.add(data)}
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": data}


def _data(obj: dict, what: str, tail: Segments | None) -> tuple[Any, int, int]:
    """(buffer, offset, nbytes) of an array map's bytes, inline or out of band."""
    if "at" in obj:
        if "data" in obj:
            raise DecodeError(f"{what}: has both inline data and an out-of-band reference")
        if tail is None:
            raise DecodeError(f"{what}: out-of-band reference in a payload without a tail")
        off, nbytes = tail.take(obj["at"], what)
        return tail.data, off, nbytes
    data = obj.get("data")
    if not isinstance(data, (bytes, bytearray)):
        raise DecodeError(f"{what}: data must be bytes")
    return data, 0, len(data)


def _check_shape(shape: Any, what: str) -> int:
    if type(shape) is not list or len(shape) > 6:
        raise DecodeError(f"{what}: bad shape {shape!r}")
    for d in shape:  # a plain loop: ``all`` over a generator costs more than the checks
        if type(d) is not int or d < 0:
            raise DecodeError(f"{what}: bad shape {shape!r}")
    n = math.prod(shape)  # exact: np.prod wraps around at 2**64 and lets forged shapes through
    # with n > 0 every dimension is at most n; only an empty array can hide a huge one
    if n > MAX_ELEMENTS or (n == 0 and shape and max(shape) > MAX_ELEMENTS):
        raise DecodeError(f"{what}: {n} elements is more than the limit {MAX_ELEMENTS}")
    return n


def check_max_shape(shape: Any, max_shape: MaxShape, what: str) -> None:
    """Refuse a shape beyond a field's largest (``None`` entries: any size), e.g. a camera image
    above the D405's 1280x720. Run on the declared shape, before any image is decoded."""
    if max_shape is None:
        return
    for d, m in zip(shape, max_shape):
        if m is not None and d > m:
            limit = "x".join("*" if x is None else str(x) for x in max_shape)
            raise DecodeError(f"{what}: shape {list(shape)} is larger than the largest allowed, {limit}")


def decode_array(obj: Any, what: str, tail: Segments | None = None, max_shape: MaxShape = None) -> np.ndarray:
    """A read-only array view of the payload; ``tail`` resolves out-of-band references."""
    if not isinstance(obj, dict):
        raise DecodeError(f"{what}: expected an array map, got {type(obj).__name__}")
    dtype = obj.get("dtype")
    dt = DTYPES.get(dtype) if isinstance(dtype, str) else None  # a list here is unhashable
    if dt is None:
        raise DecodeError(f"{what}: dtype {dtype!r} is not allowed")
    shape = obj.get("shape")
    n = _check_shape(shape, what)
    check_max_shape(shape, max_shape, what)
    buf, off, nbytes = _data(obj, what, tail)
    if nbytes != n * dt.itemsize:
        raise DecodeError(f"{what}: {nbytes} bytes for shape {shape} of {dtype} (expected {n * dt.itemsize})")
    arr = np.frombuffer(buf, dtype=dt, count=n, offset=off).reshape(shape)
    arr.flags.writeable = False  # a view of the payload, also when the caller passed a bytearray
    return arr


def encode_image(arr: np.ndarray, codec: str = "raw", jpeg_quality: int = 90, tail: Tail | None = None) -> dict[str, Any]:
    """Encode an image array. ``jpeg`` takes uint8 HxWx3 RGB; ``png`` uint8/uint16 HxW or HxWx3."""
    if codec == "raw":
        return encode_array(arr, tail)
    import cv2

    if codec == "jpeg":
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError("jpeg encoding takes uint8 HxWx3 RGB images")
        ok, buf = cv2.imencode(".jpg", arr[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    elif codec == "png":
        if arr.dtype not in (np.uint8, np.uint16):
            raise ValueError("png encoding takes uint8 or uint16 images")
        img = arr[:, :, ::-1] if arr.ndim == 3 else arr
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"unknown image codec {codec!r}; known: {IMAGE_CODECS}")
    if not ok:
        raise ValueError(f"{codec} encoding failed")
    head = {"codec": codec, "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if tail is not None and buf.nbytes >= INLINE_MAX:
        head["at"] = tail.add(memoryview(buf).cast("B"))
    else:
        head["data"] = buf.tobytes()
    return head


def decode_image(obj: Any, what: str, tail: Segments | None = None, max_shape: MaxShape = None) -> np.ndarray:
    """An image field: raw as ``decode_array``, or JPEG/PNG decoded once its declared shape, its
    embedded header and ``max_shape`` agree (a few kB of PNG can hold a consistent 8190x8192)."""
    if not isinstance(obj, dict):
        raise DecodeError(f"{what}: expected an image map, got {type(obj).__name__}")
    codec = obj.get("codec", "raw")
    if codec == "raw":
        return decode_array(obj, what, tail, max_shape)
    if codec not in IMAGE_CODECS:
        raise DecodeError(f"{what}: unknown image codec {codec!r}")
    shape, dtype = obj.get("shape"), obj.get("dtype")
    buf, off, nbytes = _data(obj, what, tail)
    if not nbytes:
        raise DecodeError(f"{what}: {codec} data must be non-empty bytes")
    data = memoryview(buf)[off:off + nbytes]
    if not isinstance(shape, list) or len(shape) not in (2, 3) or not all(type(d) is int and d > 0 for d in shape):
        raise DecodeError(f"{what}: bad shape {shape!r}")
    if math.prod(shape) > MAX_ELEMENTS:
        raise DecodeError(f"{what}: {math.prod(shape)} elements is more than the limit {MAX_ELEMENTS}")
    check_max_shape(shape, max_shape, what)
    embedded = _embedded_size(codec, data)
    if embedded is None or list(embedded) != shape[:2]:
        # checked before decoding: a few kB of PNG or a forged JPEG header can claim gigapixels
        raise DecodeError(f"{what}: {codec} data is {embedded[0]}x{embedded[1]} but the header says {shape}"
                          if embedded else f"{what}: {codec} data has no readable image header")
    import cv2

    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise DecodeError(f"{what}: {codec} data does not decode ({exc})") from None
    if img is None:
        raise DecodeError(f"{what}: {codec} data does not decode")
    if img.ndim == 3:
        img = np.ascontiguousarray(img[:, :, ::-1])
    if list(img.shape) != shape or img.dtype.str != dtype:
        raise DecodeError(f"{what}: decoded {codec} image is {img.shape} {img.dtype}, header says {shape} {dtype}")
    return img


def _embedded_size(codec: str, data: bytes | memoryview) -> tuple[int, int] | None:
    """(height, width) from a PNG IHDR or a JPEG SOF header, without decoding; None if absent."""
    if codec == "png":
        if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
            return None
        w, h = struct.unpack(">II", data[16:24])
        return h, w
    i = 2 if data[:2] == b"\xff\xd8" else len(data)
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            if i + 9 > len(data):
                return None
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return h, w
        if marker == 0xDA or length < 2:  # scan data before any frame header
            return None
        i += 2 + length
    return None
