"""A mission's settings for each service: typed values, checked against the service's own config.

The mission decides values (floats, ints, paths, a start pose), not text. ``ServiceSettings``
holds them per service under the dotted keys of that service's config dataclass, and
``check()`` resolves them with ``common.config.load_config`` on the service's config class, so
a value of the wrong type or out of range is a ``ConfigError`` naming the field before any
process starts. They are rendered to text once, at the edge: ``launcher_args`` for the
launcher's ``--set`` flags, ``env_vars`` for the compose stack's ``STEMBOT_<SERVICE>_<FIELD>``
variables; both forms read back to the same values (``common.config`` parses them).
"""

from __future__ import annotations

import importlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from common.config import load_config
from common.errors import ConfigError

CONFIG_CLASSES: dict[str, str] = {
    "slam": "services.slam.config:SlamConfig",
    "segmenter": "services.semantics.segmenter.config:SegmenterConfig",
    "mapper": "services.semantics.mapper.config:MapperConfig",
    "planner": "services.planner.config:PlannerConfig",
    "bridge": "services.bridge.config:BridgeConfig",
    "detector": "services.semantics.detector.config:DetectorConfig",
}
"""The config class each service's entry resolves (``run_service(name, <Config>, ...)``)."""


def config_class(service: str) -> type:
    """The config dataclass of ``service`` (imported on demand: config modules only)."""
    try:
        module, _, name = CONFIG_CLASSES[service].partition(":")
    except KeyError:
        raise ConfigError(f"no such service {service!r}; known: {', '.join(CONFIG_CLASSES)}") from None
    return getattr(importlib.import_module(module), name)


def render_value(value: Any) -> str:
    """The text ``common.config`` parses back to ``value`` (exact for floats: ``repr``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{value!r} cannot be passed as a setting")
        return repr(value)
    if isinstance(value, (int, str)):
        return str(value)
    if isinstance(value, (list, tuple)):
        return json.dumps([v.item() if hasattr(v, "item") else v for v in value])
    if isinstance(value, dict):
        return json.dumps(value)
    raise ConfigError(f"a setting of type {type(value).__name__} cannot be passed as text: {value!r}")


@dataclass
class ServiceSettings:
    """One service's settings for a mission: dotted config keys to typed values."""

    service: str
    values: dict[str, Any] = field(default_factory=dict)

    def update(self, more: dict[str, Any]) -> "ServiceSettings":
        """Later values win, as a later ``--set`` does."""
        self.values.update(more)
        return self

    def check(self) -> Any:
        """The service's config resolved from its defaults and these values (no file, no
        environment); a ``ConfigError`` naming the field on a bad type or range."""
        cls = config_class(self.service)
        try:
            return load_config(cls, overrides=self.values, env={})
        except ConfigError as exc:
            raise ConfigError(f"mission settings for {self.service}: {exc}") from None

    def launcher_args(self) -> list[str]:
        """``--set KEY=VALUE`` flags, one per setting."""
        out: list[str] = []
        for key, value in self.values.items():
            out += ["--set", f"{key}={render_value(value)}"]
        return out

    def env_vars(self) -> dict[str, str]:
        """``STEMBOT_<SERVICE>_<SECTION>__<FIELD>`` variables, the prefix each entry reads."""
        prefix = f"STEMBOT_{self.service.upper()}_"
        return {prefix + key.upper().replace(".", "__"): render_value(value) for key, value in self.values.items()}


def check_all(settings: dict[str, ServiceSettings]) -> None:
    """Check every service's settings (all before any process starts)."""
    for s in settings.values():
        s.check()
