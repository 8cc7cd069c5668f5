"""``common.backends``: the lazy table entries, the lookup by name and the entry point's shorthand."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import pytest

from common.backends import build_backend, lazy_backend, run_backend_service


def test_a_lazy_entry_imports_its_module_only_when_built(tmp_path, monkeypatch):
    (tmp_path / "stembot_fake_backend.py").write_text(
        "class Fake:\n    def __init__(self, section):\n        self.section = section\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "stembot_fake_backend", raising=False)
    entry = lazy_backend("stembot_fake_backend", "Fake", "fake")
    assert "stembot_fake_backend" not in sys.modules
    built = entry(SimpleNamespace(fake={"k": 1}, other=None))
    assert "stembot_fake_backend" in sys.modules
    assert built.section == {"k": 1}  # the entry hands the backend its own section only


def test_an_unknown_name_raises_the_callers_error_naming_the_known_ones():
    table = {"a": lambda c: ("a", c), "b": lambda c: ("b", c)}
    assert build_backend(table, "b", 7, KeyError, "demo") == ("b", 7)
    with pytest.raises(LookupError, match=r"unknown demo backend 'c'; known: a, b"):
        build_backend(table, "c", 7, LookupError, "demo")


def test_the_entry_point_refuses_an_unknown_backend_before_anything_opens(capsys):
    def build(service, config):  # pragma: no cover - must not run
        raise AssertionError("the service must not start")

    with pytest.raises(SystemExit) as exc:
        run_backend_service("demo", object, build, {"a": None, "b": None}, ["--backend", "c"], "", "demo")
    assert exc.value.code == 2
    assert "invalid choice: 'c'" in capsys.readouterr().err
