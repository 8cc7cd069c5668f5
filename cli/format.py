"""Human-readable rendering: messages (arrays summarised by shape, dtype and range) and the one
table printer of the command line and the benches."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from common.messages import Message


def summarise_array(a: np.ndarray) -> str:
    dims = "x".join(str(d) for d in a.shape)
    if a.size == 0:
        return f"{a.dtype}[{dims}] empty"
    if a.dtype.kind in "biuf":
        if a.ndim == 2 and a.shape == (4, 4) and a.dtype.kind == "f":
            t = a[:3, 3]
            return f"4x4 pose t=({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f})"
        if a.size <= 6:
            return f"{a.dtype}[{dims}] {np.array2string(a.ravel(), precision=4)}"
        return f"{a.dtype}[{dims}] min={a.min():.4g} max={a.max():.4g} mean={a.mean():.4g}"
    return f"{a.dtype}[{dims}]"


def to_plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return summarise_array(value)
    if isinstance(value, Message):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}  # type: ignore[arg-type]
    if isinstance(value, list):
        if len(value) > 12:
            return [to_plain(v) for v in value[:12]] + [f"... {len(value) - 12} more"]
        return [to_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    return value


def render(msg: Message, as_json: bool = False) -> str:
    plain = to_plain(msg)
    if as_json:
        return json.dumps({"schema": msg.SCHEMA, **plain}, default=str)
    lines = [f"{msg.SCHEMA}:"]
    for k, v in plain.items():
        if isinstance(v, dict):
            lines.append(f"  {k}: " + ", ".join(f"{a}={b}" for a, b in v.items()))
        else:
            lines.append(f"  {k}: {v}")
    return "\n".join(lines)


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


def table(rows: Sequence[Mapping[str, Any] | Sequence[Any]], columns: Optional[Sequence[str]] = None, *,
          titles: Optional[Mapping[str, str]] = None, align: str = "left", markdown: bool = False,
          floats: Optional[str] = None, missing: str = "", max_width: Optional[int] = None) -> str:
    """The one table printer of the command line and every bench: a row per dict, a column per key
    (``columns``, else every key in the order first seen), headed by ``titles`` where given. A row
    may also be a list of cells, one per column in order.

    Plain tables pad to the widest cell (``align`` left or right) under a rule line; ``markdown``
    writes a pipe table for the docs. ``floats`` is a format spec for float cells; a None, NaN or
    absent cell prints ``missing``; ``max_width`` cuts long cells (free-text status columns)."""
    if align not in ("left", "right"):
        raise ValueError(f"align {align!r} must be 'left' or 'right'")
    if not rows:
        return "(nothing)"
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows if isinstance(r, Mapping) for k in r))
    head = [(titles or {}).get(c, c) for c in columns]
    cells = [[_cell(r.get(c) if isinstance(r, Mapping) else r[i], floats, missing, max_width)
              for i, c in enumerate(columns)] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(head)]

    def line(values: Sequence[str]) -> str:
        return "  ".join(v.rjust(w) if align == "right" else v.ljust(w) for v, w in zip(values, widths)).rstrip()

    return "\n".join([line(head), "  ".join("-" * w for w in widths)] + [line(row) for row in cells])


def _cell(value: Any, floats: Optional[str], missing: str, max_width: Optional[int]) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return missing
    text = format(value, floats) if floats and isinstance(value, float) else str(value)
    return text[:max_width] if max_width else text
