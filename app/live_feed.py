"""Bus side of the live views: subscribe, decode, and hand typed messages to the pure keepers
(``LiveTable``, ``MissionStateTracker``). Nothing is kept here, so what a view shows depends
only on what arrived, never on when the screen was refreshed."""

from __future__ import annotations

from typing import Callable

from cli.live_table import LiveTable
from app.mission_state import MissionStateTracker
from common.bus import Bus
from common.errors import DecodeError
from common.keys import Keys
from common.messages import Action, ActionStatus, Goal, Message, PlannerStatus, Pose, ServiceInfo

MISSION_TOPICS: dict[str, type[Message]] = {
    "planner/status": PlannerStatus, "planner/goal": Goal, "cmd/action": Action,
    "cmd/status": ActionStatus, "slam/pose": Pose,
}
"""What the mission line is made of (the planner's own info too, ``feed_mission_state``)."""


def _decoding(cls: type[Message], sink: Callable[[Message], None]) -> Callable[[str, bytes], None]:
    def on_sample(key: str, payload: bytes) -> None:
        try:
            msg = cls.decode(payload)
        except DecodeError:
            return  # a bad payload says nothing about the mission; the sender's own stats count it
        sink(msg)
    return on_sample


def feed_table(bus: Bus, keys: Keys, table: LiveTable) -> list[object]:
    """Every service's info and liveliness into ``table``; returns the handles to undeclare."""
    return [bus.subscribe(keys.info_all, _decoding(ServiceInfo, table.on_info)),  # type: ignore[arg-type]
            bus.watch_alive(keys.alive_all, lambda key, up: table.on_alive(key.rsplit("/", 1)[-1], up))]


def feed_mission_state(bus: Bus, keys: Keys, tracker: MissionStateTracker) -> list[object]:
    """The mission line's topics into ``tracker``; returns the handles to undeclare."""
    subs = [bus.subscribe(keys.topic(t), _decoding(cls, tracker.on_message)) for t, cls in MISSION_TOPICS.items()]
    subs.append(bus.subscribe(keys.info("planner"), _decoding(ServiceInfo, tracker.on_message)))
    return subs


def undeclare(handles: list[object]) -> None:
    for h in handles:
        h.undeclare()  # type: ignore[attr-defined]
