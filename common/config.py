"""Service configuration: a dataclass per service, resolved in one place.

Order (later wins): the dataclass defaults, an optional file (TOML or JSON; YAML when PyYAML
is installed), the environment (``STEMBOT_<SERVICE>_<FIELD>``, nested fields joined by ``__``),
then ``--set field=value`` flags. Values from text are parsed by the field's type, and a
dataclass may define ``validate()`` to check ranges. Any problem is one ``ConfigError`` that
names the field and where the value came from, raised before the service opens a session.
The resolved config is printed at start (``config_summary``) so a log always shows what ran.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tomllib
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

from common.errors import ConfigError

T = TypeVar("T")


class ConfigSection:
    """Base of every service's config dataclasses, so all check themselves the same way:
    ``validate()`` runs this section's own ``check()``, then every nested section's ``validate()``.
    A section overrides ``check()`` only; the top level is named ``<Service>Config``."""

    def check(self) -> None:
        """This section's own ranges (nested sections are checked by ``validate``)."""

    def require_positive(self, *names: str, prefix: str = "") -> None:
        """``require_positive`` on each named field of this section, the error naming it
        ``prefix + name`` (the section's dotted key, e.g. ``"search."``)."""
        for name in names:
            require_positive(f"{prefix}{name}", getattr(self, name))

    def validate(self) -> None:
        self.check()
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, ConfigSection):
                value.validate()


def require_positive(name: str, value: float) -> None:
    """``ConfigError`` unless ``value`` is a positive finite number (the commonest range check)."""
    import math

    if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
        raise ConfigError(f"{name} must be a positive finite number, got {value!r}")


def require_one_of(name: str, value: Any, choices: typing.Iterable[Any]) -> None:
    """``ConfigError`` unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{name} {value!r} is not one of {', '.join(map(str, choices))}")


def _parse_text(text: str, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if text.strip().lower() in ("none", "null", ""):
            return None
        hint, origin = args[0], typing.get_origin(args[0])
    try:
        if hint is bool:
            t = text.strip().lower()
            if t in ("1", "true", "yes", "on"):
                return True
            if t in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"{text!r} is not a boolean")
        if hint is int:
            return int(text)
        if hint is float:
            return float(text)
        if hint is str:
            return text
        if origin in (list, tuple):
            value = json.loads(text) if text.strip().startswith("[") else [t for t in text.split(",") if t.strip()]
            (item, *_) = typing.get_args(hint) or (str,)
            parsed = [_parse_text(str(v), item, where) if isinstance(v, str) else v for v in value]
            return tuple(parsed) if origin is tuple else parsed
        if origin is dict or hint is dict:
            return json.loads(text)
    except (ValueError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{where}: cannot parse {text!r} as {getattr(hint, '__name__', hint)}: {exc}") from None
    raise ConfigError(f"{where}: fields of type {hint!r} cannot be set from text")


def _check_type(value: Any, hint: Any, where: str) -> Any:
    full_hint = hint
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None:
            return None
        hint = [a for a in typing.get_args(hint) if a is not type(None)][0]
        origin = typing.get_origin(hint)
    if isinstance(value, str) and hint is not str:
        return _parse_text(value, full_hint, where)  # the full hint, so "none" can mean None
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (int, float, str, bool):
        if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
            raise ConfigError(f"{where}: expected {hint.__name__}, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        items = [v if item is Any or item is Ellipsis else _check_type(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    return value


def _apply(cfg: Any, updates: Mapping[str, Any], source: str, prefix: str = "") -> Any:
    """Return a copy of dataclass ``cfg`` with dotted-key ``updates`` applied (``prefix``: the
    dotted path of ``cfg`` itself, so errors in a section name the full key)."""
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in dataclasses.fields(cfg)}
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    for key, value in updates.items():
        head, _, rest = key.partition(".")
        if head not in names:
            raise ConfigError(f"{source}: unknown setting {prefix + key!r} for {type(cfg).__name__}; known: {', '.join(sorted(names))}")
        if rest or (isinstance(value, dict) and dataclasses.is_dataclass(getattr(cfg, head))):
            sub = nested.setdefault(head, {})
            if rest:
                sub[rest] = value
            else:
                sub.update({k: v for k, v in value.items()})
        else:
            if dataclasses.is_dataclass(getattr(cfg, head)):
                raise ConfigError(f"{source}: {prefix + key!r} is a section; set its fields ({prefix}{key}.FIELD)")
            flat[head] = _check_type(value, hints[head], f"{source}: {prefix}{key}")
    for head, sub in nested.items():
        inner = getattr(cfg, head)
        if not dataclasses.is_dataclass(inner):
            raise ConfigError(f"{source}: {prefix + head!r} has no sub-settings")
        flat[head] = _apply(inner, sub, source, f"{prefix}{head}.")
    try:
        return dataclasses.replace(cfg, **flat)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    text = p.read_text()
    try:
        if p.suffix == ".toml":
            return tomllib.loads(text)
        if p.suffix == ".json":
            return json.loads(text)
        if p.suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError:
                raise ConfigError(f"{p}: YAML configs need PyYAML; use TOML or JSON") from None
            return yaml.safe_load(text) or {}
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise ConfigError(f"config file {str(p)!r}: {exc}") from None
    raise ConfigError(f"config file {str(p)!r}: use .toml, .json or .yaml")


def env_updates(cls_or_cfg: Any, prefix: str, env: Mapping[str, str]) -> dict[str, str]:
    """Settings from ``PREFIX_FIELD`` (nested: ``PREFIX_SECTION__FIELD``) variables."""
    names = {f.name for f in dataclasses.fields(cls_or_cfg)}
    out = {}
    for k, v in env.items():
        if not k.startswith(prefix):
            continue
        dotted = k[len(prefix):].lower().replace("__", ".")
        if dotted.split(".")[0] in names:
            out[dotted] = v
    return out


def load_config(cls: type[T], *, file: str | None = None, env_prefix: str | None = None,
                overrides: Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None,
                base: T | None = None) -> T:
    """Resolve a config dataclass from defaults, file, environment and overrides."""
    cfg: Any = base if base is not None else cls()
    env = os.environ if env is None else env
    if file:
        cfg = _apply(cfg, _flatten(read_config_file(file)), f"config file {file}")
    if env_prefix:
        cfg = _apply(cfg, env_updates(cfg, env_prefix, env), "environment")
    if overrides:
        cfg = _apply(cfg, dict(overrides), "--set")
    validate = getattr(cfg, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError:
            raise
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{cls.__name__}: {exc}") from None
    return cfg


def parse_sets(values: list[str] | None) -> dict[str, str]:
    out = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value
    return out


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("settings")
    g.add_argument("--config", metavar="FILE", help="settings file (.toml, .json)")
    g.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one setting (repeatable), e.g. --set rate_hz=10")


def config_from_args(cls: type[T], args: argparse.Namespace, env_prefix: str, **kw: Any) -> T:
    return load_config(cls, file=getattr(args, "config", None), env_prefix=env_prefix,
                       overrides=parse_sets(getattr(args, "set", None)), **kw)


def config_dict(cfg: Any) -> dict[str, Any]:
    """A plain, msgpack-able dict of a config (for ServiceInfo and result files)."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, (bool, int, float, str)) or v is None:
            return v
        return str(v)
    return plain(cfg)


def config_summary(cfg: Any) -> str:
    return " ".join(f"{k}={v}" for k, v in _flatten(config_dict(cfg)).items())
