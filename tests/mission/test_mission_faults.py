"""Kill a service mid-mission: the planner stops sending actions, the bridge holds the motors
stopped, and the mission completes once the service is back.

One mission kills mapper, slam, segmenter and planner in turn (SIGKILL, like a crash), each after
the robot made progress since the previous one came back. The mapper goes first, as soon as
the goal is active. A restarted mapper starts from its resume map (``resume_file``, written
every 3 s); before it kept none, and since the camera sees the stem only from ~12 cm above the
body, a map restarted higher up no longer covered the goal ("unreachable"). Each stays down for a hold time, then
the launcher starts it again. Asserted on the bus log, per outage: no action is sent while the
service is down (after the time the planner needs to notice: the action in flight and the one
queued behind it finish, a stale map takes ``map_stale_s``), robot/state says the motors stand
still after that plus the queued motion, and at the end the goal is reached in the simulator's
truth. The bridge is not killed here: in sim mode it hosts the simulated world, so a restart
would put the robot back at its start (docs/bridge.md, "Crash recovery").

No timing is asserted beyond these generous delays; the hold times only make the outages long
enough to observe.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mission_attempts import first_success
from app.mission import MissionConfig, run_mission

pytestmark = pytest.mark.timeout(900)

MAP_STALE_S = 6.0     # the planner's horizon.map_stale_s in this test (default 10 s; fusions come ~1 Hz)
SEND_GRACE_S = 1.0    # a pose (or map) already in flight may still start one action
MOTION_GRACE_S = 2.5  # the running and the queued action (0.5 s each) end, with margin for load
MAP_SERVICES = ("mapper", "segmenter")
MAP_GRACE_S = 3.0     # deltas received before the outage are still built and installed (s under load)


def grace(name: str) -> float:
    """How long after the outage starts the planner may still send: a pose or a map in flight."""
    return MAP_STALE_S + MAP_GRACE_S if name in MAP_SERVICES else SEND_GRACE_S


class Outages:
    """``on_running`` hook: kill each service in turn, hold it down, start it again.

    For slam and planner the outage starts at the kill. For mapper and segmenter it starts at
    the last ``map/delta`` seen (a backlog of labels may still be fused after a segmenter dies,
    and the planner rightly plans on it), and the service is held down until the map has been
    stale for long enough to see the planner stop and the motors stand still."""

    def __init__(self, names: list[str], every_actions: int = 2) -> None:
        self.todo = list(names)
        self.every = every_actions
        self.windows: list[tuple[str, float, float, float]] = []  # (service, t_kill, t_quiet, t_restart)
        self._down: tuple[str, float] | None = None
        self._next_at = 0
        self._deltas = (0, 0.0)  # (count, time it last changed)

    def __call__(self, launcher, log) -> None:
        now = time.monotonic()
        with log.lock:
            sent = sum(1 for _, a in log.actions if a.primitive != "STOP")
            ok = bool(log.poses) and log.poses[-1][3] != "lost"
            deltas = log.deltas
        if deltas != self._deltas[0]:
            self._deltas = (deltas, now)
        if self._down is None:
            if self.todo and sent >= self._next_at and ok:
                name = self.todo.pop(0)
                launcher.restart = False  # held down by the test; started again below
                launcher.kill(name)
                self._down = (name, now)
            return
        name, t_kill = self._down
        quiet = max(t_kill, self._deltas[1]) if name in MAP_SERVICES else t_kill
        hold = grace(name) + MOTION_GRACE_S + 2.0
        if now - quiet >= hold or now - t_kill > 60.0:
            launcher.watch_once()  # reap it
            if launcher.procs[name].popen is None:
                launcher.start(name)
            launcher.restart = True
            self.windows.append((name, t_kill, quiet, time.monotonic()))
            self._down = None
            self._next_at = sent + self.every


def _mission_with_outages(out_dir):
    """One mission with every service but the bridge killed in turn; the safety checks (no action,
    motors stopped while a service is down) must hold in every attempt."""
    outages = Outages(["mapper", "slam", "segmenter", "planner"])
    cfg = MissionConfig(plant="dracaena", climb_m=0.22, timeout_s=300, out_dir=str(out_dir), quiet=True,
                        settings={"planner": {"horizon.map_stale_s": MAP_STALE_S},
                                    "slam": {"anchor": "sim_truth"}})
    result = run_mission(cfg, on_running=outages)
    log = result.log
    assert [w[0] for w in outages.windows] == ["mapper", "slam", "segmenter", "planner"], \
        f"not every service was killed before the mission ended: {outages.windows}; {result.reason}"
    for name, t_kill, t_quiet, t_up in outages.windows:
        notice = t_quiet + grace(name)
        with log.lock:
            sent = [(t - t_kill, a.id) for t, a in log.actions if a.primitive != "STOP" and notice < t < t_up]
            samples = [(t - t_kill, m) for t, m in log.robot if notice + MOTION_GRACE_S < t < t_up]
        assert t_up - t_kill < 60.0, f"{name} down: the map never went stale ({t_quiet - t_kill:.1f} s)"
        assert not sent, f"{name} down: actions sent {sent}"
        assert samples, f"{name} down: no robot/state from the bridge"
        assert not any(m for _, m in samples), f"{name} down: the motors moved: {samples}"
    with log.lock:  # SLAM after its restart continues in the old map's frame (the resume relocalises)
        errors = [(t, float(np.linalg.norm(T[:3, 3] - log.truth[seq][1][:3, 3])))
                  for seq, _, T, state, _, t in log.poses if state != "lost" and seq in log.truth]
        restarted = [t for t, _ in errors if t > next(w[3] for w in outages.windows if w[0] == "slam")]
    assert restarted, "no pose after SLAM's restart"
    worst = max(errors, key=lambda e: e[1])
    timeline = [(round(t - result.t_goal_sent, 1), round(e * 1000, 1)) for t, e in errors[:: max(1, len(errors) // 25)]]
    result.fault_summary = (f"{result.reason or 'reached'}; SLAM worst {worst[1] * 1000:.0f} mm off the truth; "
                            f"(s, mm): {timeline}")
    result.slam_worst_m = worst[1]
    return result, outages


def test_killing_a_service_stops_the_robot_and_the_mission_completes_after_its_restart(tmp_path):
    # Completion after the restarts: the mapper and SLAM resume from their files (the map, the
    # pose and local map), the planner its goal; one retry as for every live mission.
    (result, outages), failed = first_success(lambda i: _mission_with_outages(tmp_path / f"attempt{i}"),
                                              lambda r: r[0].reached and r[0].slam_worst_m <= 0.03,
                                              lambda r: r[0].fault_summary)
    log = result.log
    assert result.reached and result.slam_worst_m <= 0.03, failed
    from sim.robot import default_T_body_camera

    with log.lock:
        last = log.truth[max(log.truth)][1]
        after = [t for t, a in log.actions if a.primitive != "STOP" and t > outages.windows[-1][3]]
    assert after, "nothing was sent after the last restart"
    body = last @ np.linalg.inv(default_T_body_camera())
    assert np.linalg.norm(body[:3, 3] - result.mission.goal) < 0.03
