"""Low-level payload codec: msgpack maps, numpy arrays and images, with strict checks.

An array travels as ``{"dtype": "<u2", "shape": [h, w], "data": bytes}``. An image may instead be
compressed: ``{"codec": "jpeg" | "png", "shape": [...], "dtype": ..., "data": bytes}``; JPEG is for
RGB (lossy, ~10x smaller), PNG for 16-bit depth (lossless). Decoding never trusts a length or a
shape: it checks the byte count against dtype x shape before it builds a view, so a truncated or
forged payload becomes a ``DecodeError`` and never a crash or a huge allocation.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np

from common.errors import DecodeError

ALLOWED_DTYPES = {
    "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8", "|b1",
}
IMAGE_CODECS = ("raw", "jpeg", "png")
MAX_ELEMENTS = 64 * 1024 * 1024  # no field of ours is larger; refuses forged shapes early


def packb(obj: dict[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpackb(data: bytes | bytearray | memoryview, what: str) -> dict[str, Any]:
    """Unpack one msgpack map. Any msgpack or type error becomes a ``DecodeError``."""
    try:
        obj = msgpack.unpackb(
            data, raw=False, strict_map_key=True, max_bin_len=len(data), max_str_len=len(data),
            max_array_len=len(data), max_map_len=len(data),
        )
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise DecodeError(f"{what}: payload is not valid msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"{what}: payload is a {type(obj).__name__}, expected a map")
    return obj


def _dtype_str(arr: np.ndarray) -> str:
    return arr.dtype.newbyteorder("<").str if arr.dtype.byteorder == ">" else arr.dtype.str


def encode_array(arr: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(arr)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    # a byte view, not ``tobytes()``: msgpack copies it into its buffer anyway, and a second
    # copy of a 1.5 MB frame costs ~0.15 ms (a memoryview cannot be cast when the array is empty)
    data = memoryview(a).cast("B") if a.ndim and a.size else a.tobytes()
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": data}


def decode_array(obj: Any, what: str) -> np.ndarray:
    if not isinstance(obj, dict):
        raise DecodeError(f"{what}: expected an array map, got {type(obj).__name__}")
    dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:  # a list here is unhashable
        raise DecodeError(f"{what}: dtype {dtype!r} is not allowed")
    if not isinstance(shape, list) or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape) or len(shape) > 6:
        raise DecodeError(f"{what}: bad shape {shape!r}")
    if not isinstance(data, (bytes, bytearray)):
        raise DecodeError(f"{what}: data must be bytes")
    n = math.prod(shape)  # exact: np.prod wraps around at 2**64 and lets forged shapes through
    if n > MAX_ELEMENTS or any(d > MAX_ELEMENTS for d in shape):
        raise DecodeError(f"{what}: {n} elements is more than the limit {MAX_ELEMENTS}")
    dt = np.dtype(dtype)
    if len(data) != n * dt.itemsize:
        raise DecodeError(f"{what}: {len(data)} bytes for shape {shape} of {dtype} (expected {n * dt.itemsize})")
    return np.frombuffer(data, dtype=dt).reshape(shape)


def encode_image(arr: np.ndarray, codec: str = "raw", jpeg_quality: int = 90) -> dict[str, Any]:
    """Encode an image array. ``jpeg`` takes uint8 HxWx3 RGB; ``png`` uint8/uint16 HxW or HxWx3."""
    if codec == "raw":
        return encode_array(arr)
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
    return {"codec": codec, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": buf.tobytes()}


def decode_image(obj: Any, what: str) -> np.ndarray:
    if not isinstance(obj, dict):
        raise DecodeError(f"{what}: expected an image map, got {type(obj).__name__}")
    codec = obj.get("codec", "raw")
    if codec == "raw":
        return decode_array(obj, what)
    if codec not in IMAGE_CODECS:
        raise DecodeError(f"{what}: unknown image codec {codec!r}")
    shape, dtype, data = obj.get("shape"), obj.get("dtype"), obj.get("data")
    if not isinstance(data, (bytes, bytearray)) or not data:
        raise DecodeError(f"{what}: {codec} data must be non-empty bytes")
    if not isinstance(shape, list) or len(shape) not in (2, 3) or not all(isinstance(d, int) and d > 0 for d in shape):
        raise DecodeError(f"{what}: bad shape {shape!r}")
    if math.prod(shape) > MAX_ELEMENTS:
        raise DecodeError(f"{what}: {math.prod(shape)} elements is more than the limit {MAX_ELEMENTS}")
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


def _embedded_size(codec: str, data: bytes) -> tuple[int, int] | None:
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
