"""MCAP recording and replay of raw payloads (library level, over the in-process bus)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Action, EStop, Pose
from common.recording import McapRecorder, RecordingError, is_command_key, read_mcap, replay

pytestmark = pytest.mark.timeout(60)
K = Keys("rec")
T0 = 1_700_000_000_000_000_000


def pose(i: int) -> bytes:
    return Pose(seq=i, stamp_ns=T0 + i, T_world_camera=np.eye(4)).encode()


@pytest.fixture
def mixed(tmp_path):
    """A recording of 5 poses with an action and an e-stop among them, 20 ms apart."""
    path = tmp_path / "mixed.mcap"
    items = [(K.topic("slam/pose"), pose(i)) for i in range(5)]
    items.insert(2, (K.topic("cmd/action"), Action(id="a1", primitive="UP").encode()))
    items.insert(4, (K.topic("cmd/estop"), EStop(engaged=True).encode()))
    with McapRecorder(path) as rec:
        for i, (key, payload) in enumerate(items):
            rec.add(key, payload, T0 + i * 20_000_000)
    return path, items


def test_recording_round_trip(mixed):
    path, items = mixed
    got = list(read_mcap(path))
    assert [(m.key, m.payload) for m in got] == items
    assert [m.log_time_ns - T0 for m in got] == [i * 20_000_000 for i in range(len(items))]
    assert [m.schema for m in got][:3] == ["Pose", "Pose", "Action"]
    only = list(read_mcap(path, ["stembot/*/cmd/**"]))
    assert [m.key for m in only] == [K.topic("cmd/action"), K.topic("cmd/estop")]


def test_replay_skips_commands_unless_asked(mixed):
    path, items = mixed
    bus = MemoryBus()
    bus.subscribe("stembot/**", lambda k, p: None)
    n = replay(bus, read_mcap(path), rate=10.0)
    assert n == 5 and all(not is_command_key(k) for k, _ in bus.sent)
    assert [p for _, p in bus.sent] == [p for k, p in items if "cmd/" not in k]
    bus2 = MemoryBus()
    bus2.subscribe("stembot/**", lambda k, p: None)
    assert replay(bus2, read_mcap(path), rate=10.0, include_commands=True) == len(items)
    assert bus2.sent == items


def test_replay_keeps_the_timing_scaled_by_rate(mixed):
    path, _ = mixed
    bus = MemoryBus()
    times = []
    bus.subscribe("stembot/**", lambda k, p: times.append(time.perf_counter()))
    replay(bus, read_mcap(path), rate=0.5, include_commands=True)
    gaps = np.diff(times)
    assert np.all(np.abs(gaps - 0.040) < 0.010), gaps  # 20 ms recorded, played at half speed


def test_replay_loop_until_stopped(mixed):
    path, _ = mixed
    bus = MemoryBus()
    bus.subscribe("stembot/**", lambda k, p: None)
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    n = replay(bus, read_mcap(path), rate=4.0, loop=True, stop=stop)
    assert n > 5 and stop.is_set()
    with pytest.raises(ValueError):
        replay(bus, read_mcap(path), rate=0)


def test_missing_and_damaged_files(tmp_path, mixed):
    with pytest.raises(RecordingError, match="does not exist"):
        list(read_mcap(tmp_path / "nope.mcap"))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file" * 10)
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        list(read_mcap(junk))
    path, _ = mixed
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        list(read_mcap(cut))
    with pytest.raises(RecordingError, match="does not exist"):
        McapRecorder(tmp_path / "no" / "such" / "folder.mcap")
