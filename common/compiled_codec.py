"""Per-class straight-line encoders and decoders for messages, generated once per class.

The generic plan of ``common.messages`` calls one checker and one converter per field and builds
each field's error path as it goes; for a pose that is most of its encoding and decoding time.
This module writes, per message class, one Python function that checks every field inline (types,
ranges, choices, finiteness, rigidity) and builds the map or the message in one expression.

A generated function is a fast path only: it answers ``None`` whenever a value is not in the
exact form it knows (a numpy scalar, an int in a float field, a bad value, a missing key), and the
caller then runs the generic plan, which accepts or refuses with its one clear error. So the fast
path never accepts what the generic path refuses, and the payloads it writes are byte for byte the
generic ones (same keys, same order, same values).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from common.codec import encode_array, encode_image
from common.errors import DecodeError

#: (self, tail, head) -> the field map (``head`` first), or None: use the generic path
FastEncoder = Callable[[Any, Any, dict], Optional[dict]]
#: (field map, tail) -> the message, or None: use the generic path
FastDecoder = Callable[[dict, Any], Any]


@dataclass(frozen=True)
class FieldInfo:
    """What the generator needs of one field (``common.messages._compile`` fills it in)."""

    name: str
    kind: str                  # plain, array, image, message, messages (``common.messages``)
    hint: Any                  # the field's type, Optional removed
    nullable: bool
    rng: Any = None            # a ``Range`` (ints: at least int64), or None
    choices: Optional[tuple[str, ...]] = None
    spec: Any = None           # the ``ArraySpec`` of an array field
    check: Any = None          # the generic encode checker (value, what), raises DecodeError
    decode: Any = None         # the generic decoder (value, what, name, tail)
    nested: Any = None         # the nested message class (kinds message and messages)


_MISS = object()  # a key absent from the decoded map


def rigid_ok16(vals: tuple[float, ...], tol: float) -> bool:
    """True if 16 finite values in row order are a rigid 4x4 transform within ``tol``: the test of
    ``common.messages.rigid_error16`` written as chained comparisons, with no call per entry
    (``abs`` and ``max`` calls were most of a pose's check)."""
    a, b, c, _, d, e, f, _, g, h, i, _, l0, l1, l2, l3 = vals
    m, one = 1.0 + tol, -tol
    return (-m <= a <= m and -m <= b <= m and -m <= c <= m and -m <= d <= m and -m <= e <= m
            and -m <= f <= m and -m <= g <= m and -m <= h <= m and -m <= i <= m
            and one <= l0 <= tol and one <= l1 <= tol and one <= l2 <= tol and one <= l3 - 1.0 <= tol
            and one <= a * a + d * d + g * g - 1.0 <= tol and one <= b * b + e * e + h * h - 1.0 <= tol
            and one <= c * c + f * f + i * i - 1.0 <= tol and one <= a * b + d * e + g * h <= tol
            and one <= a * c + d * f + g * i <= tol and one <= b * c + e * f + h * i <= tol
            and one <= a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) - 1.0 <= tol)


def small_ok(spec: Any, vals: tuple[float, ...], tol: float) -> bool:
    """True if ``vals`` (a small array's values) pass ``spec``'s finiteness and rigidity: a finite
    sum means every value is finite (NaN and inf survive a sum); otherwise the generic check decides."""
    if not math.isfinite(sum(vals)):
        return False
    return not spec.rigid or rigid_ok16(vals, tol)


def build(cls: type, fields: list[FieldInfo], fast_of: Callable[[type], tuple], rigid_tol: float,
          ) -> tuple[Optional[FastEncoder], Optional[FastDecoder]]:
    """The fast encoder and decoder of ``cls`` (``fast_of(nested_cls)`` gives a nested class's
    pair, each never None)."""
    env: dict[str, Any] = {"ndarray": np.ndarray, "isfinite": math.isfinite, "DecodeError": DecodeError,
                           "cls": cls, "fast_of": fast_of, "small_ok": small_ok, "tol": rigid_tol, "MISS": _MISS}
    enc = _encoder_source(cls, fields, env)
    dec = _decoder_source(cls, fields, env)
    exec(compile(enc + "\n" + dec, f"<codec {cls.__name__}>", "exec"), env)  # noqa: S102 - our own source
    return env["enc"], env["dec"]



def _scalar_test(i: int, f: FieldInfo, v: str, env: dict[str, Any]) -> list[str] | None:
    """Lines that return None unless ``v`` is an exact bool / int / float / str of the field
    (in range, one of its choices); None for a field of another kind. Encoder and decoder alike."""
    if f.kind != "plain":
        return None
    if f.hint is bool:
        return [f"if type({v}) is not bool: return None"]
    if f.hint in (int, float):
        return _number_test(i, f, v, env)
    if f.hint is str:
        test = [f"if type({v}) is not str: return None"]
        if f.choices:
            env[f"choices{i}"] = frozenset(f.choices)
            test.append(f"if {v} not in choices{i}: return None")
        return test
    return None


def _number_test(i: int, f: FieldInfo, v: str, env: dict[str, Any]) -> list[str]:
    """Lines that return None unless ``v`` is an exact int/float within the field's range."""
    lines = []
    if f.hint is int:
        lines.append(f"if type({v}) is not int: return None")
    else:
        lines.append(f"if type({v}) is not float or not isfinite({v}): return None")
    r = f.rng
    if r is not None:
        env[f"lo{i}"], env[f"hi{i}"] = r.lo, r.hi
        cond = f"lo{i} <= {v} <= hi{i}"
        if r.or_zero:
            cond = f"({cond} or {v} == 0)"
        lines.append(f"if not {cond}: return None")
    return lines


def _small_names(i: int, spec: Any, env: dict[str, Any]) -> None:
    dstr, shape, nbytes, fmt = spec.small
    env[f"spec{i}"], env[f"dstr{i}"], env[f"shape{i}"] = spec, dstr, shape
    env[f"dims{i}"], env[f"nbytes{i}"], env[f"unpack{i}"] = list(shape), nbytes, struct.Struct(fmt).unpack
    env[f"dt{i}"] = np.dtype(dstr)


def _encoder_source(cls: type, fields: list[FieldInfo], env: dict[str, Any]) -> str:
    body, items = [], []
    post = getattr(cls, "__post_init__", None)
    for i, f in enumerate(fields):
        v = f"v{i}"
        env[f"what{i}"] = f"{cls.__name__}.{f.name}"
        lines = [f"{v} = self.{f.name}"]
        test: list[str] = []
        out = v
        scalar = _scalar_test(i, f, v, env)
        if scalar is not None:
            test = scalar
        elif f.kind == "plain":
            if f.check is not None:
                env[f"check{i}"] = f.check
                test = ["try:", f"    check{i}({v}, what{i})", "except DecodeError:", "    return None"]
        elif f.kind == "array" and f.spec.small is not None:
            _small_names(i, f.spec, env)
            test = [f"if type({v}) is not ndarray or {v}.dtype.str != dstr{i} or {v}.shape != shape{i}: return None",
                    f"b{i} = {v}.tobytes()"]
            if f.spec.finite or f.spec.rigid:
                test.append(f"if not small_ok(spec{i}, unpack{i}(b{i}), tol): return None")
            out = f"{{'dtype': dstr{i}, 'shape': list(shape{i}), 'data': b{i}}}"
        elif f.kind in ("array", "image"):
            env[f"check{i}"] = f.check
            test = ["try:", f"    check{i}({v}, what{i})", "except DecodeError:", "    return None"]
            env["encode_array"], env["encode_image"] = encode_array, encode_image
            if f.kind == "array":
                test.append(f"o{i} = encode_array({v}, tail)")
            else:
                codec = f"self.{f.spec.codec_field}" if f.spec.codec_field else "'raw'"
                test += ["try:", f"    o{i} = encode_image({v}, {codec}, tail=tail)",
                         "except (TypeError, ValueError):", "    return None"]
            out = f"o{i}"
        elif f.kind == "message":
            env[f"nested{i}"] = f.nested
            test = [f"if type({v}) is not nested{i}: return None",
                    f"o{i} = fast_of(nested{i})[0]({v}, tail, {{}})", f"if o{i} is None: return None"]
            out = f"o{i}"
        else:  # a list of messages
            env[f"nested{i}"] = f.nested
            test = [f"if type({v}) is not list: return None", f"o{i} = []",
                    f"e{i} = fast_of(nested{i})[0]",
                    f"for x in {v}:",
                    f"    if type(x) is not nested{i}: return None",
                    f"    y = e{i}(x, tail, {{}})",
                    "    if y is None: return None",
                    f"    o{i}.append(y)"]
            out = f"o{i}"
        if f.nullable:  # None travels as it is
            lines += [f"if {v} is None:", f"    o{i} = None", "else:"] + ["    " + t for t in test]
            lines.append(f"    o{i} = {out}")
            out = f"o{i}"
        else:  # a type test (first line of ``test``) refuses None too
            if not test or not test[0].startswith("if type("):
                lines.append(f"if {v} is None: return None")
            lines += test
        body += lines
        items.append(f"{f.name!r}: {out}")
    if post is not None:
        body += ["try:", "    self.__post_init__()", "except Exception:", "    return None"]
    src = ["def enc(self, tail, head):"] + ["    " + line for line in body]
    src.append("    return {**head, " + ", ".join(items) + "}")
    return "\n".join(src)


def _decoder_source(cls: type, fields: list[FieldInfo], env: dict[str, Any]) -> str:
    body, args = [], []
    for i, f in enumerate(fields):
        v = f"v{i}"
        env[f"name{i}"] = f.name
        lines = [f"{v} = obj.get({f.name!r}, MISS)"]
        test: list[str] = []
        scalar = _scalar_test(i, f, v, env)
        if scalar is not None:
            test = scalar
        elif f.kind == "array" and f.spec.small is not None:
            _small_names(i, f.spec, env)
            test = [f"if type({v}) is not dict or len({v}) != 3 or {v}.get('shape') != dims{i} "
                    f"or {v}.get('dtype') != dstr{i}: return None",
                    f"d{i} = {v}.get('data')",
                    f"if type(d{i}) is not bytes or len(d{i}) != nbytes{i}: return None"]
            if f.spec.finite or f.spec.rigid:
                test.append(f"if not small_ok(spec{i}, unpack{i}(d{i}), tol): return None")
            test.append(f"{v} = ndarray(shape{i}, dt{i}, d{i})  # read-only: a view of bytes")
        elif f.kind == "message":
            env[f"nested{i}"] = f.nested
            test = [f"if type({v}) is not dict: return None",
                    f"{v} = fast_of(nested{i})[1]({v}, tail)", f"if {v} is None: return None"]
        else:  # the generic decoder of the field (lists, maps, large arrays, images, lists of messages)
            env[f"decode{i}"] = f.decode
            test = ["try:", f"    {v} = decode{i}({v}, {cls.__name__!r}, name{i}, tail)",
                    "except DecodeError:", "    return None"]
        typed = bool(test) and test[0].startswith("if type(")  # refuses MISS and None too
        if f.nullable:
            lines += [f"if {v} is MISS: return None", f"if {v} is not None:"] + ["    " + t for t in test]
        else:
            if not typed:
                lines += [f"if {v} is MISS or {v} is None: return None"]
            lines += test
        body += lines
        args.append(v)
    body += ["try:", "    return cls(" + ", ".join(args) + ")", "except (TypeError, ValueError):", "    return None"]
    return "\n".join(["def dec(obj, tail):"] + ["    " + line for line in body])
