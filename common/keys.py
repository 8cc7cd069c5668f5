"""The key space. Every key expression of the project is built here and nowhere else.

Keys are ``stembot/<robot>/<name>``. The robot id lets several robots share one router; a
laptop that subscribes to ``stembot/**`` sees every robot.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "stembot"
_ROBOT_RE = re.compile(r"^[A-Za-z0-9_\-]+$")

QOS_KINDS = ("stream", "state", "command")


@dataclass(frozen=True)
class Topic:
    """One topic: the message type it carries (its schema name), its QoS kind and what it is for.

    QoS kinds (``common.bus``): ``stream`` loses old samples rather than slow the producer,
    ``state`` is reliable but may drop for a slow subscriber, ``command`` is reliable and blocks.
    ``query`` marks a topic answered by a queryable rather than published."""

    schema: str
    qos: str
    doc: str
    query: bool = False

    def __post_init__(self) -> None:
        if self.qos not in QOS_KINDS:
            raise ValueError(f"QoS kind {self.qos!r} is not one of {QOS_KINDS}")

    @property
    def message_class(self) -> type:
        """The ``common.messages`` class of this topic (imported late: keys stays light)."""
        from common.messages import REGISTRY

        return REGISTRY[self.schema]


# The single manifest of the key space: ``stembot status``, the runtime's checks of each node's
# declared interface, the QoS of every output and the key tables of the docs all read it.
TOPICS: dict[str, Topic] = {
    "camera/rgbd": Topic("Frame", "stream", "RGB-D frames from the bridge (newest only, drop when slow)"),
    "robot/tof": Topic("TofReading", "stream", "VL6180X distance readings from the Nano"),
    "robot/state": Topic("RobotState", "state", "motor commands, PID state, link and e-stop state"),
    "cmd/action": Topic("Action", "command", "action primitives for the robot (planner only)"),
    "cmd/status": Topic("ActionStatus", "command",
                        "lifecycle of each action: accepted, running, done, failed, rejected"),
    "cmd/estop": Topic("EStop", "command",
                       "emergency stop: engaged or released (operator only; the router latches the newest)"),
    "slam/pose": Topic("Pose", "stream", "world-from-camera pose of each processed frame"),
    "slam/trajectory": Topic("Trajectory", "state", "corrected keyframe poses after a loop closure"),
    "semantics/labels": Topic("Labels", "stream", "per-pixel class index and confidence (the segmenter contract)"),
    "map/delta": Topic("MapDelta", "state", "changed voxels with their full new state"),
    "map/snapshot": Topic("MapSnapshot", "state", "whole map at (epoch, seq); a queryable", query=True),
    "planner/goal": Topic("Goal", "command", "a state goal or a visibility goal"),
    "planner/plan": Topic("Plan", "state", "the current plan, for viewers"),
    "planner/status": Topic("PlannerStatus", "state", "planner state and the reason for it"),
    "sim/truth": Topic("Pose", "stream", "ground-truth camera pose from the simulator (evaluation only)"),
    "semantics/detections": Topic("Detections", "stream",
                                  "pests found per frame: box, class, confidence, depth (the detector contract)"),
    "semantics/pests": Topic("Pests", "state",
                             "fused 3D pest positions with confidence, one per pest however often seen"),
    "info": Topic("ServiceInfo", "state", "per-service interface and statistics, published periodically"),
}


def validate_robot_id(robot: str) -> str:
    """Return ``robot`` if it is a valid single key chunk; raise ``ValueError`` otherwise."""
    if not _ROBOT_RE.match(robot or ""):
        raise ValueError(f"robot id {robot!r} must be letters, digits, '_' or '-'")
    return robot


@dataclass(frozen=True)
class Keys:
    """Key expressions for one robot id."""

    robot: str = "stembot"

    def __post_init__(self) -> None:
        validate_robot_id(self.robot)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.robot}"

    def topic(self, name: str) -> str:
        """Full key of a topic from ``TOPICS`` (``'slam/pose'`` -> ``'stembot/<robot>/slam/pose'``)."""
        if name not in TOPICS:
            raise KeyError(f"unknown topic {name!r}; known: {', '.join(sorted(TOPICS))}")
        return f"{self.prefix}/{name}"

    def relative(self, key: str) -> str:
        """Topic name of a full key of this robot, or the key itself when it is not ours."""
        p = self.prefix + "/"
        return key[len(p):] if key.startswith(p) else key

    def info(self, service: str) -> str:
        return f"{self.prefix}/info/{service}"

    def alive(self, service: str) -> str:
        return f"{self.prefix}/alive/{service}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"

    @property
    def info_all(self) -> str:
        return f"{self.prefix}/info/*"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def topic_of(key: str) -> str | None:
    """The topic name in a full key of any robot (``stembot/r1/slam/pose`` -> ``slam/pose``)."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    name = parts[2]
    if name.startswith("info/"):
        return "info"
    return name if name in TOPICS else None
