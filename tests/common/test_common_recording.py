"""MCAP recording and replay of raw payloads (library level, over the in-process bus)."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Action, EStop, Pose
from common.recording import McapRecorder, RecordingError, is_command_key, read_mcap, recover_mcap, replay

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


class _SimClock:
    """A clock that moves only when the replay sleeps (a busy-wait ``sleep(0)`` moves it 0.1 ms)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += max(s, 1e-4)


def test_replay_keeps_the_timing_scaled_by_rate(mixed):
    path, _ = mixed
    bus = MemoryBus()
    clock = _SimClock()
    times = []
    bus.subscribe("stembot/**", lambda k, p: times.append(clock()))
    replay(bus, read_mcap(path), rate=0.5, include_commands=True, clock=clock, sleep=clock.sleep)
    gaps = np.diff(times)
    assert np.all(np.abs(gaps - 0.040) < 2e-4), gaps  # 20 ms recorded, played at half speed
    times.clear()
    replay(bus, read_mcap(path), rate=2.0, include_commands=True, clock=clock, sleep=clock.sleep)
    assert np.all(np.abs(np.diff(times) - 0.010) < 2e-4)  # and at double speed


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
    with pytest.raises(RecordingError, match="does not exist"):
        McapRecorder(tmp_path / "no" / "such" / "folder.mcap")
    with pytest.raises(RecordingError, match="cannot write"):
        McapRecorder("/dev/full")  # a full disk from the first byte


# -- nothing lost on a crash or a full disk (issue 22, point 5) --------------------------------------
def test_a_cut_recording_reads_up_to_its_last_complete_chunk(tmp_path, caplog):
    path = tmp_path / "long.mcap"
    with McapRecorder(path, chunk_bytes=4096) as rec:  # many chunks
        for i in range(200):
            rec.add(K.topic("slam/pose"), pose(i), T0 + i)
    data = path.read_bytes()
    for keep in (len(data) // 3, len(data) * 2 // 3, len(data) - 20):
        cut = tmp_path / f"cut{keep}.mcap"
        cut.write_bytes(data[:keep])
        caplog.clear()
        got = list(read_mcap(cut))
        seqs = [Pose.decode(m.payload).seq for m in got]
        assert seqs == list(range(len(seqs))) and len(seqs) > 200 * keep / len(data) - 60, (keep, len(seqs))
        assert sum("was not closed" in m for m in caplog.messages) == 1
    fixed = tmp_path / "fixed.mcap"
    assert recover_mcap(tmp_path / f"cut{len(data) // 3}.mcap", fixed) > 0
    partial = list(read_mcap(tmp_path / f"cut{len(data) // 3}.mcap"))
    caplog.clear()
    assert list(read_mcap(fixed)) == partial
    assert not any("was not closed" in m for m in caplog.messages)  # a finished file now


KILLED = r"""
import sys, time
import numpy as np
from common.messages import Pose
from common.recording import McapRecorder
rec = McapRecorder(sys.argv[1], flush_s=float(sys.argv[2]))
print("started", flush=True)
for i in range(int(sys.argv[3])):
    rec.add("stembot/rec/slam/pose", Pose(seq=i, stamp_ns=i, T_world_camera=np.eye(4)).encode())
    print(i, flush=True)
    time.sleep(0.01)
time.sleep(60)  # killed here, the recording never closed
"""


def _record_and_kill(tmp_path, name: str, n: int, flush_s: float = 0.2) -> tuple[list, int]:
    path = tmp_path / name
    child = subprocess.Popen([sys.executable, "-c", KILLED, str(path), str(flush_s), str(n)], stdout=subprocess.PIPE,
                             text=True)
    lines = [child.stdout.readline() for _ in range(n + 1)]
    time.sleep(2 * flush_s + 0.3)  # longer than a flush: everything added is in complete chunks
    os.kill(child.pid, signal.SIGKILL)
    child.wait(10)
    assert lines[0].strip() == "started"
    return list(read_mcap(path)), path.stat().st_size


def test_a_recording_killed_with_sigkill_is_readable(tmp_path):
    got, size = _record_and_kill(tmp_path, "killed.mcap", 100)
    assert [Pose.decode(m.payload).seq for m in got] == list(range(100))
    got, size = _record_and_kill(tmp_path, "early.mcap", 0)  # killed before any message: an empty MCAP
    assert got == [] and size > 0


def test_record_recover_rewrites_a_killed_recording(tmp_path):
    _record_and_kill(tmp_path, "run.mcap", 30)
    out = subprocess.run([sys.executable, "-m", "cli.main", "record", "--recover", str(tmp_path / "run.mcap")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "recovered 30 messages" in out.stderr
    fixed = tmp_path / "run.recovered.mcap"
    from mcap.reader import make_reader

    with open(fixed, "rb") as fh:  # finished: the summary says how many
        assert make_reader(fh).get_summary().statistics.message_count == 30
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap" * 10)
    out = subprocess.run([sys.executable, "-m", "cli.main", "record", "--recover", str(junk)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "not a readable MCAP" in out.stderr and "Traceback" not in out.stderr


def test_the_queue_is_bounded_in_bytes(tmp_path, monkeypatch):
    from common import recording

    gate = threading.Event()
    real_write = recording.McapFile.write
    monkeypatch.setattr(recording.McapFile, "write", lambda self, *a: (gate.wait(10), real_write(self, *a))[1])
    payload = pose(0)
    rec = McapRecorder(tmp_path / "slow.mcap", max_queue_bytes=10 * len(payload))
    accepted = [rec.add(K.topic("slam/pose"), payload) for _ in range(50)]  # the writer is stuck
    assert 10 <= sum(accepted) <= 11 and rec.dropped == 50 - sum(accepted)
    assert rec._queued <= 10 * len(payload)
    gate.set()
    rec.close()
    assert len(list(read_mcap(tmp_path / "slow.mcap"))) == sum(accepted)


def test_a_write_error_ends_the_recording_with_an_error(tmp_path, monkeypatch):
    from common import recording

    def full(self, *a):
        raise OSError(errno.ENOSPC, "No space left on device")

    path = tmp_path / "full.mcap"
    rec = McapRecorder(path)
    rec.add(K.topic("slam/pose"), pose(0))
    deadline = time.monotonic() + 5
    while rec.count < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    monkeypatch.setattr(recording.McapFile, "write", full)
    rec.add(K.topic("slam/pose"), pose(1))
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.error is not None and "No space left on device" in str(rec.error)
    with pytest.raises(RecordingError, match="No space left"):
        rec.add(K.topic("slam/pose"), pose(2))
    with pytest.raises(RecordingError, match=r"writing .*full\.mcap.* failed after 1 messages: OSError"):
        rec.close()
    assert [Pose.decode(m.payload).seq for m in read_mcap(path)] == [0]  # what was written stays readable
