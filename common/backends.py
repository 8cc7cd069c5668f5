"""Picking a service's backend by name from its explicit table, with one error naming the known ones.

The segmenter's and the detector's registries are the same lookup over different tables; each
passes its own error class, so a caller catches what its service raises.
"""

from __future__ import annotations

from typing import Callable, Mapping, TypeVar

C = TypeVar("C")
T = TypeVar("T")


def build_backend(backends: Mapping[str, Callable[[C], T]], name: str, config: C, error: type[Exception],
                  what: str) -> T:
    """``backends[name](config)``; ``error`` naming the known backends when ``name`` is not one."""
    try:
        build = backends[name]
    except KeyError:
        raise error(f"unknown {what} backend {name!r}; known: {', '.join(backends)}") from None
    return build(config)
