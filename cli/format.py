"""Human-readable rendering of messages: arrays summarised by shape, dtype and range."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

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


def table(rows: list[dict[str, Any]], columns: list[str] | None = None) -> str:
    if not rows:
        return "(nothing)"
    columns = columns or list(rows[0].keys())
    cells = [[str(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    out = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(out)
