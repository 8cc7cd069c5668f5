"""The topic table ``common.keys.TOPICS`` is the one manifest: the docs' key tables match it, each
node's declared ``Interface`` names only its topics, and the runtime holds a service to its
declaration (topics, message classes, QoS kinds) and publishes it in ``ServiceInfo``."""

from __future__ import annotations

import importlib
import re
import time
from pathlib import Path

import pytest

from common.bus import MemoryBus
from common.keys import QOS_KINDS, TOPICS, Keys, Topic
from common.messages import REGISTRY, Frame, Pose, ServiceInfo
from common.runtime import Interface, InterfaceError, Service

ROOT = Path(__file__).resolve().parents[2]
KEYS = Keys("manifest")
NODES = ["services.bridge.node", "services.slam.node", "services.semantics.segmenter.node",
         "services.semantics.mapper.node", "services.planner.node"]
_ROW = re.compile(r"^\|\s*`(?P<topic>[^`]+)`\s*\|\s*(?P<message>[^|]+?)\s*\|\s*(?P<qos>[^|]+?)\s*\|")


def doc_key_rows(path: Path) -> dict[str, tuple[str, str]]:
    """topic -> (message cell, QoS cell) of every key-table row (``| `topic` | message | qos |``)."""
    rows: dict[str, tuple[str, str]] = {}
    in_table = False
    for line in path.read_text().splitlines():
        if line.startswith("| topic | message | QoS kind"):
            in_table = True
            continue
        if in_table and not line.startswith("|"):
            in_table = False
        m = _ROW.match(line) if in_table else None
        if m:
            rows[m["topic"].replace("/<service>", "")] = (m["message"], m["qos"])
    return rows


@pytest.mark.parametrize("doc", ["docs/ARCHITECTURE.md", "README.md"])
def test_the_docs_key_tables_match_the_topic_table(doc):
    rows = doc_key_rows(ROOT / doc)
    if doc == "README.md" and not rows:
        pytest.skip("the README has no key table (it points to ARCHITECTURE.md)")
    rows.pop("alive", None)  # a liveliness token, not a topic
    assert set(rows) == set(TOPICS), f"{doc}: missing {set(TOPICS) - set(rows)}, extra {set(rows) - set(TOPICS)}"
    for name, (message, qos) in rows.items():
        t = TOPICS[name]
        if t.query:
            assert message == f"{t.schema} (queryable)", (doc, name, message)
        else:
            assert (message, qos) == (t.schema, t.qos), (doc, name)


def test_every_topic_names_a_message_class_and_a_qos_kind():
    for name, t in TOPICS.items():
        assert t.qos in QOS_KINDS and t.doc, name
        assert t.message_class is REGISTRY[t.schema] and t.message_class.SCHEMA == t.schema, name
    with pytest.raises(ValueError):
        Topic("Pose", "fast", "no such QoS kind")


@pytest.mark.parametrize("module", NODES)
def test_each_node_declares_its_interface_once_and_no_other_manifest(module):
    mod = importlib.import_module(module)
    assert isinstance(mod.INTERFACE, Interface)
    assert mod.INTERFACE.outputs, f"{module} writes nothing"
    assert set(mod.INTERFACE.inputs) | set(mod.INTERFACE.outputs) <= set(TOPICS)
    assert not hasattr(mod, "INPUTS") and not hasattr(mod, "OUTPUTS"), "a second, unread manifest"


def test_an_interface_of_an_unknown_topic_is_refused():
    with pytest.raises(InterfaceError, match="unknown topic"):
        Interface(inputs=("slam/poses",))


@pytest.fixture
def svc():
    s = Service("unit", MemoryBus(), KEYS, info_period_s=0.05)
    s.declare(Interface(inputs=("slam/pose",), outputs=("planner/plan", "map/snapshot")))
    yield s
    s.close()


def test_the_runtime_refuses_topics_outside_the_declaration(svc):
    with pytest.raises(InterfaceError, match="declared inputs"):
        svc.latest("camera/rgbd", Frame)
    with pytest.raises(InterfaceError, match="declared outputs"):
        svc.output("cmd/action")
    with pytest.raises(InterfaceError, match="carries Pose"):
        svc.ordered("slam/pose", Frame, lambda m: None)
    with pytest.raises(InterfaceError, match="already declared"):
        svc.declare(Interface(outputs=("cmd/action",)))


def test_output_qos_comes_from_the_table(svc):
    assert svc.output("planner/plan").kind == TOPICS["planner/plan"].qos == "state"
    with pytest.raises(InterfaceError, match="is a state topic"):
        svc.output("planner/plan", "stream")
    assert svc.output("planner/plan", qos="command").kind == "command"  # a bench's explicit override
    with pytest.raises(InterfaceError, match="not one of"):
        svc.output("planner/plan", qos="fast")


def test_service_info_publishes_the_declared_interface(svc):
    infos: list[ServiceInfo] = []
    svc.bus.subscribe(KEYS.info("unit"), lambda k, p: infos.append(ServiceInfo.decode(p)))
    svc.latest("slam/pose", Pose)
    out = svc.output("planner/plan")
    svc.start()
    deadline = time.monotonic() + 10
    while not infos:
        assert time.monotonic() < deadline, "no ServiceInfo"
        time.sleep(0.01)
    assert infos[-1].inputs == [KEYS.topic("slam/pose")]
    assert infos[-1].outputs == [KEYS.topic("planner/plan"), KEYS.topic("map/snapshot")]  # declared, not just opened
    assert out.kind == "state"
