"""``ConfigSection.require_positive``: the one positive-value check every service's sections use."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest

from common.config import ConfigSection
from common.errors import ConfigError


@dataclass
class _Section(ConfigSection):
    rate_hz: float = 2.0
    count: int = 3
    offset: float = 0.0

    def check(self) -> None:
        self.require_positive("rate_hz", "count", prefix="demo.")


def test_positive_values_pass():
    _Section().validate()


@pytest.mark.parametrize("field,value", [("rate_hz", 0.0), ("rate_hz", -1.0), ("count", 0),
                                         ("rate_hz", math.inf), ("rate_hz", math.nan)])
def test_each_named_field_is_checked_and_named_with_the_prefix(field, value):
    with pytest.raises(ConfigError, match=rf"demo\.{field} must be a positive finite number"):
        replace(_Section(), **{field: value}).validate()


def test_fields_not_named_are_not_checked():
    replace(_Section(), offset=-5.0).validate()


def test_no_prefix_names_the_bare_field():
    with pytest.raises(ConfigError, match=r"^offset must be"):
        _Section(offset=0.0).require_positive("offset")
