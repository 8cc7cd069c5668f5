"""A service's swappable backends: the table entries, the lookup by name, and the entry point.

The segmenter's and the detector's registries are the same lookup over different tables; each
passes its own error class, so a caller catches what its service raises. Entries import their
backend's module only when that backend is built, so a service never loads a heavy backend
(torch, SAM) that its config does not pick.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping, Optional, TypeVar

C = TypeVar("C")
T = TypeVar("T")


def lazy_backend(module: str, factory: str, section: str) -> Callable[[Any], Any]:
    """A table entry that builds ``module.factory(config.<section>)``, importing ``module`` then."""
    def build(config: Any) -> Any:
        return getattr(importlib.import_module(module), factory)(getattr(config, section))

    build.__qualname__ = build.__name__ = f"lazy_{factory}"
    return build


def build_backend(backends: Mapping[str, Callable[[C], T]], name: str, config: C, error: type[Exception],
                  what: str) -> T:
    """``backends[name](config)``; ``error`` naming the known backends when ``name`` is not one."""
    try:
        build = backends[name]
    except KeyError:
        raise error(f"unknown {what} backend {name!r}; known: {', '.join(backends)}") from None
    return build(config)


def run_backend_service(name: str, config_cls: type, build: Callable[..., Optional[Callable[[], None]]],
                        backends: Mapping[str, Any], argv: list[str] | None, description: str,
                        module: str) -> int:
    """``run_service`` for a service with a backend table: ``--backend NAME`` is the same as
    ``--set <name>.backend=NAME``, checked against the table before any bus opens."""
    from common.runtime import backend_shorthand, run_service

    rest = backend_shorthand(argv, f"{name}.backend", backends)
    return run_service(name, config_cls, build, argv=rest, description=description, module=module)
