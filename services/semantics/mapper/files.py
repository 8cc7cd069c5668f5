"""Map files: snapshots (msgpack or .npz) and PLY point clouds. The package's only file I/O.

Snapshot files (``stembot map save``, ``map eval --snapshot``):

- ``.msgpack`` (or ``.mpk``): the bytes of one ``MapSnapshot`` message, exactly as the
  ``map/snapshot`` queryable answers (schema ``MapSnapshot``, version 1: epoch, seq, stamp_ns,
  resolution [m], classes, keys int32 (N, 3) signed voxel indices with centres at
  ``(key + 0.5) * resolution``, logodds float32/float16 (N, K) over ``classes``, free = 0).
- ``.npz``: the same fields as arrays: ``keys``, ``logodds``, ``resolution``, ``classes``
  (unicode array), ``epoch``, ``seq``, ``stamp_ns``.

PLY files: vertices with float ``x y z``, optional ``red green blue`` (uchar) and an integer
``label`` (the ground-truth ids: 1 traversable, 2 obstacle, 3 other; 0 none). Reading accepts
ascii and binary PLY (little or big endian) and ignores the other elements and properties.
"""

from __future__ import annotations

import os

import numpy as np

from common.errors import DecodeError, StembotError
from common.messages import MapSnapshot


class MapFileError(StembotError):
    """A map or point-cloud file is missing, malformed or of an unknown format."""


# -- snapshots ------------------------------------------------------------------------------------
def save_snapshot(path: str, snap: MapSnapshot) -> None:
    ext = os.path.splitext(path)[1].lower()
    if ext in (".msgpack", ".mpk"):
        with open(path, "wb") as fh:
            fh.write(snap.encode())
    elif ext == ".npz":
        np.savez_compressed(path, keys=snap.keys, logodds=snap.logodds, resolution=np.float64(snap.resolution),
                            classes=np.array(snap.classes, dtype=str), epoch=np.int64(snap.epoch),
                            seq=np.int64(snap.seq), stamp_ns=np.int64(snap.stamp_ns))
    else:
        raise MapFileError(f"{path}: snapshot files end in .msgpack, .mpk or .npz")


def load_snapshot(path: str) -> MapSnapshot:
    if not os.path.isfile(path):
        raise MapFileError(f"snapshot file {path!r} does not exist")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext in (".msgpack", ".mpk"):
            with open(path, "rb") as fh:
                return MapSnapshot.decode(fh.read())
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return MapSnapshot(epoch=int(z["epoch"]), seq=int(z["seq"]), stamp_ns=int(z["stamp_ns"]),
                                   resolution=float(z["resolution"]), classes=[str(c) for c in z["classes"]],
                                   keys=np.asarray(z["keys"], np.int32), logodds=np.asarray(z["logodds"], np.float32))
    except DecodeError as exc:
        raise MapFileError(f"{path}: {exc}") from None
    except (KeyError, ValueError, OSError) as exc:
        raise MapFileError(f"{path}: not a snapshot file ({exc})") from None
    raise MapFileError(f"{path}: snapshot files end in .msgpack, .mpk or .npz")


# -- PLY -------------------------------------------------------------------------------------------
CLASS_COLOURS = {1: (40, 170, 60), 2: (250, 150, 20), 3: (150, 150, 150), 0: (90, 90, 200)}
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def ply_bytes(points: np.ndarray, labels: np.ndarray | None = None, colours: np.ndarray | None = None) -> bytes:
    """A binary little-endian PLY of points, coloured by label unless colours are given."""
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    n = len(pts)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        fields.append(("label", "<i4"))
    rec = np.zeros(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colours is None:
        lab = np.zeros(n, int) if labels is None else np.asarray(labels).astype(int)
        table = np.zeros((256, 3), np.uint8)
        for k, c in CLASS_COLOURS.items():
            table[k] = c
        colours = table[np.clip(lab, 0, 255)]
    colours = np.asarray(colours, np.uint8).reshape(n, 3)
    rec["red"], rec["green"], rec["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    if labels is not None:
        rec["label"] = np.asarray(labels, np.int32)
    props = "".join(f"property {t} {name}\n" for name, t in
                    [("x", "float"), ("y", "float"), ("z", "float"), ("red", "uchar"), ("green", "uchar"),
                     ("blue", "uchar")] + ([("label", "int")] if labels is not None else []))
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n{props}end_header\n"
    return header.encode("ascii") + rec.tobytes()


def write_ply(path: str, points: np.ndarray, labels: np.ndarray | None = None,
              colours: np.ndarray | None = None) -> None:
    with open(path, "wb") as fh:
        fh.write(ply_bytes(points, labels, colours))


def parse_ply(data: bytes, what: str = "PLY") -> dict[str, np.ndarray]:
    """The vertex properties of a PLY file as arrays (``x``, ``y``, ``z``, ``label``, ...)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MapFileError(f"{what}: not a PLY file")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[nl + 1:]
    fmt, elements = None, []
    for line in header:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property" and elements:
            if parts[1] == "list":
                elements[-1][2].append((parts[4], None))
            else:
                if parts[1] not in _PLY_TYPES:
                    raise MapFileError(f"{what}: unknown property type {parts[1]!r}")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MapFileError(f"{what}: unknown format {fmt!r}")
    if fmt == "ascii":
        lines = body.decode("ascii", "replace").splitlines()
        row = 0
        for name, count, props in elements:
            if name == "vertex":
                if any(t is None for _, t in props):
                    raise MapFileError(f"{what}: list properties on vertices are not supported")
                try:
                    arr = np.array([ln.split()[:len(props)] for ln in lines[row:row + count]], float).reshape(count, len(props))
                except ValueError as exc:
                    raise MapFileError(f"{what}: bad vertex data ({exc})") from None
                return {p: arr[:, i].astype(t) for i, (p, t) in enumerate(props)}
            row += count
        raise MapFileError(f"{what}: no vertex element")
    order = "<" if fmt == "binary_little_endian" else ">"
    offset = 0
    for name, count, props in elements:
        if any(t is None for _, t in props):
            if name == "vertex":
                raise MapFileError(f"{what}: list properties on vertices are not supported")
            raise MapFileError(f"{what}: element {name!r} with lists comes before the vertices")
        dt = np.dtype([(p, order + t) for p, t in props])
        if name == "vertex":
            if len(body) < offset + count * dt.itemsize:
                raise MapFileError(f"{what}: file is truncated")
            rec = np.frombuffer(body, dt, count, offset)
            return {p: rec[p].astype(rec[p].dtype.newbyteorder("=")) for p, _ in props}
        offset += count * dt.itemsize
    raise MapFileError(f"{what}: no vertex element")


def read_ply(path: str) -> dict[str, np.ndarray]:
    if not os.path.isfile(path):
        raise MapFileError(f"PLY file {path!r} does not exist")
    with open(path, "rb") as fh:
        return parse_ply(fh.read(), path)
