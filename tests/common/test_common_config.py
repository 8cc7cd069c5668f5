"""Service config resolution: defaults < file < environment < --set, with one clear error per bad value."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from typing import Optional

import pytest

from common.config import (add_config_arguments, config_dict, config_from_args, config_summary, load_config,
                           parse_sets)
from common.errors import ConfigError

PREFIX = "STEMBOT_TESTSVC_"


@dataclass
class Gains:
    kp: float = 20.0
    kd: float = 5.0
    label: str = "pid"


@dataclass
class Cfg:
    rate_hz: float = 10.0
    count: int = 3
    enabled: bool = True
    tags: list[str] = field(default_factory=lambda: ["a"])
    limit: Optional[float] = None
    gains: Gains = field(default_factory=Gains)

    def validate(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")


def test_defaults():
    cfg = load_config(Cfg, env_prefix=PREFIX, env={})
    assert cfg == Cfg()


def test_each_layer_overrides_the_one_before(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('rate_hz = 5\ncount = 7\nenabled = false\n[gains]\nkp = 1.5\nlabel = "file"\n')
    env = {f"{PREFIX}COUNT": "8", f"{PREFIX}GAINS__KP": "2.5", "OTHER_COUNT": "99"}
    cfg = load_config(Cfg, file=str(f), env_prefix=PREFIX, env=env, overrides={"gains.kp": "3.5"})
    assert cfg.rate_hz == 5.0 and isinstance(cfg.rate_hz, float)  # from the file (int coerced to float)
    assert cfg.enabled is False                                   # file
    assert cfg.count == 8                                         # env over file
    assert cfg.gains.kp == 3.5                                    # --set over env over file
    assert cfg.gains.label == "file" and cfg.gains.kd == 5.0      # nested: untouched fields keep defaults
    assert cfg.tags == ["a"]


def test_json_file_and_text_parsing(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"tags": ["x", "y"], "gains": {"kd": 1}}))
    env = {f"{PREFIX}ENABLED": "off", f"{PREFIX}LIMIT": "0.25"}
    cfg = load_config(Cfg, file=str(f), env_prefix=PREFIX, env=env, overrides={"tags": "p,q", "count": "12"})
    assert cfg.tags == ["p", "q"] and cfg.gains.kd == 1.0 and cfg.enabled is False and cfg.limit == 0.25 and cfg.count == 12
    assert load_config(Cfg, env={}, overrides={"limit": "none"}).limit is None
    assert load_config(Cfg, env={}, overrides={"tags": '["m", "n"]'}).tags == ["m", "n"]


@pytest.mark.parametrize("overrides, field_name", [
    ({"count": "abc"}, "count"),
    ({"rate_hz": "fast"}, "rate_hz"),
    ({"enabled": "maybe"}, "enabled"),
    ({"gains.kp": "x"}, "gains.kp"),
    ({"gains.nope": "1"}, "nope"),
    ({"nope": "1"}, "nope"),
    ({"gains": "3"}, "gains"),
    ({"rate_hz": "-1"}, "rate_hz"),  # validate()
])
def test_bad_override_names_the_field(overrides, field_name):
    with pytest.raises(ConfigError, match=field_name):
        load_config(Cfg, env={}, overrides=overrides)


def test_bad_env_value_names_field_and_source():
    with pytest.raises(ConfigError, match=r"environment.*count"):
        load_config(Cfg, env_prefix=PREFIX, env={f"{PREFIX}COUNT": "many"})


@pytest.mark.parametrize("text, field_name", [
    ('count = 1.5\n', "count"),
    ('enabled = 1\n', "enabled"),
    ('tags = "x"\n[gains]\nkp = "hot"\n', "kp"),
    ('[gains]\nzz = 1\n', "zz"),
])
def test_bad_file_value_names_the_field(tmp_path, text, field_name):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=field_name):
        load_config(Cfg, file=str(f), env={})


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Cfg, file=str(tmp_path / "missing.toml"), env={})
    broken = tmp_path / "b.toml"
    broken.write_text("rate_hz = = 3")
    with pytest.raises(ConfigError, match="b.toml"):
        load_config(Cfg, file=str(broken), env={})
    other = tmp_path / "c.ini"
    other.write_text("x")
    with pytest.raises(ConfigError, match="toml"):
        load_config(Cfg, file=str(other), env={})


def test_flags_through_argparse(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("count = 4\n")
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    args = parser.parse_args(["--config", str(f), "--set", "rate_hz=2", "--set", "gains.label=x=y"])
    cfg = config_from_args(Cfg, args, PREFIX, env={f"{PREFIX}COUNT": "5", f"{PREFIX}RATE_HZ": "3"})
    assert (cfg.count, cfg.rate_hz, cfg.gains.label) == (5, 2.0, "x=y")
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_sets(["novalue"])


def test_config_dict_and_summary_are_plain():
    cfg = Cfg()
    d = config_dict(cfg)
    assert d["gains"] == {"kp": 20.0, "kd": 5.0, "label": "pid"} and d["tags"] == ["a"]
    json.dumps(d)
    s = config_summary(cfg)
    assert "gains.kp=20.0" in s and "rate_hz=10.0" in s
