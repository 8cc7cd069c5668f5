"""``docs/ARCHITECTURE.md`` is a true map of the code: every path it cites exists, every module it
names imports, and its table of service interfaces is each node's declared ``INTERFACE``."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "ARCHITECTURE.md"
_CODE = re.compile(r"`([^`\s]+)`")
_ROW = re.compile(r"^\| (\w+) \| `python -m ([\w.]+)` \| `([\w/.]+)` \| (.*) \| (.*) \|$")
_PATHLIKE = re.compile(r"^[\w.-]+(/[\w.*<>-]*)+$|^[\w-]+\.(py|md|yaml|toml|json|sh)$")
_SECTION = re.compile(r"^### \w+ \(`([\w/]+)/`")  # "### bridge (`services/bridge/`; ...)"


def _cited_paths() -> list[tuple[str, str]]:
    """(cited text, path it resolves to) for every backticked path: repository-relative, relative
    to the package of the module-map section it stands in, or to a folder cited before it on the
    same line (``sim/``: ``plants.py``)."""
    out, base = [], ""
    for line in DOC.read_text().splitlines():
        m = _SECTION.match(line)
        if m or line.startswith("## ") or line.startswith("### The other parts"):
            base = m.group(1) if m else ""
        folders: list[str] = []
        for text in _CODE.findall(line):
            text = text.rstrip(",;:.")
            if "<" in text or "*" in text or not _PATHLIKE.match(text) or text.startswith(("cmd/", "slam/", "map/",
                                                                                              "camera/", "robot/",
                                                                                              "semantics/", "planner/",
                                                                                              "info/", "alive/", "sim/truth")):
                continue
            candidates = [text] + ([f"{base}/{text}"] if base else []) + [f"{f}/{text}" for f in reversed(folders)]
            path = next((c for c in candidates if (ROOT / c.rstrip("/")).exists()), text)
            out.append((text, path))
            if (ROOT / path.rstrip("/")).exists():
                folders.append(path.rstrip("/") if path.endswith("/") else str(Path(path).parent))
    return out


def test_every_path_it_cites_exists():
    cited = _cited_paths()
    assert len(cited) > 100, "the module map cites the code"
    missing = sorted({text for text, path in cited if not (ROOT / path.rstrip("/")).exists()})
    assert not missing, f"ARCHITECTURE.md cites paths that do not exist: {missing}"


def _interface_rows() -> dict[str, tuple[str, str, list[str], list[str]]]:
    rows = {}
    for line in DOC.read_text().splitlines():
        m = _ROW.match(line)
        if m:
            topics = [re.findall(r"`([^`]+)`", cell) for cell in (m.group(4), m.group(5))]
            rows[m.group(1)] = (m.group(2), m.group(3), *topics)
    return rows


def test_the_interface_table_is_each_nodes_declaration():
    rows = _interface_rows()
    assert set(rows) == {"bridge", "slam", "segmenter", "mapper", "detector", "planner"}
    for service, (module, node_path, inputs, outputs) in rows.items():
        assert (ROOT / module.replace(".", "/") / "__main__.py").is_file(), (service, module)
        assert node_path == module.replace(".", "/") + "/node.py", (service, node_path)
        interface = importlib.import_module(module + ".node").INTERFACE
        assert inputs == list(interface.inputs), (service, "inputs")
        assert outputs == list(interface.outputs), (service, "outputs")


def _module_classes() -> list[tuple[str, str]]:
    """(module path, name) for every "`module.py`: `Name`" of the per-service module maps."""
    out, base = [], ""
    for line in DOC.read_text().splitlines():
        m = _SECTION.match(line)
        if m or line.startswith("## ") or line.startswith("### The other parts"):
            base = m.group(1) if m else ""
        if base:
            out += [(f"{base}/{mod}", name) for mod, name in re.findall(r"`([\w/]+\.py)`: `(\w+)`", line)]
    return out


def test_the_classes_of_the_module_maps_are_in_the_modules_named():
    pairs = _module_classes()
    assert len(pairs) >= 12, pairs  # each service's config, node and core class
    missing = [(path, name) for path, name in pairs
               if not hasattr(importlib.import_module(path[:-3].replace("/", ".")), name)]
    assert not missing, f"ARCHITECTURE.md's module maps name classes the modules do not have: {missing}"


def _dotted_names() -> list[str]:
    """Every backticked ``package.module.Name`` of the project's own packages."""
    names = set()
    for text in _CODE.findall(DOC.read_text()):
        if re.fullmatch(r"(common|services|sim|app|cli|bench)(\.\w+)+", text) and \
                text.rsplit(".", 1)[1] not in ("py", "md", "yaml", "toml", "json", "sh"):
            names.add(text)
    return sorted(names)


def test_every_dotted_name_it_cites_resolves():
    names = _dotted_names()
    assert len(names) > 5
    unresolved = []
    for name in names:
        parts = name.split(".")
        for cut in range(len(parts), 0, -1):  # the longest importable module, then attributes
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            try:
                for attr in parts[cut:]:
                    obj = getattr(obj, attr)
            except AttributeError:
                unresolved.append(name)
            break
        else:
            unresolved.append(name)
    assert not unresolved, f"ARCHITECTURE.md names what the code does not have: {unresolved}"
