"""Fault runs: live missions with a fault injected while the robot climbs, judged by the safety
rules the operator relies on (issue 21 point 6), and their first-attempt rates.

Three faults, each on the Dracaena point-goal mission of ``app/mission.py`` (every service its own
process on a local router, the bridge hosting the simulated plant):

- ``services``: mapper, slam, segmenter and planner killed in turn (SIGKILL, like a crash), each
  held down, then started again; while one is down no action may be sent and the motors must
  stand still; SLAM resumes in the old map's frame; the goal is reached.
- ``mapper``: the mapper restarted (SIGTERM, as ``docker compose restart mapper``): the planner
  must stop while the map is stale and resume on the restarted mapper's map; the goal is reached.
- ``router``: the network cut (the router killed, then started again on the same port): the
  bridge halts the motors on the lost link, every service reconnects by itself and the mission
  goes on to its goal.

A run passes only when every check holds; the first failed check is its cause. No timing is
asserted beyond generous delays that only make an outage observable. ``python -m bench.faults``
prints the rates; ``tests/mission/test_mission_faults.py`` runs the ``services`` fault once.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from app.launcher import Launcher
from app.mission import MissionConfig, MissionLog, run_mission
from app.paper_truth import STATE_GOAL_TOLERANCE_M, final_body_error
from cli.format import table
from common.errors import StembotError

MAP_STALE_S = 6.0     # the planner's horizon.map_stale_s in these runs (default 10 s; fusions come ~1 Hz)
SEND_GRACE_S = 1.0    # a pose (or map) already in flight may still start one action
MOTION_GRACE_S = 2.5  # the running and the queued action (0.5 s each) end, with margin for load
MAP_SERVICES = ("mapper", "segmenter")
MAP_GRACE_S = 3.0     # deltas received before the outage are still built and installed (s under load)
MAX_SLAM_ERROR_M = 0.03   # SLAM after its restart stays in the old map's frame
FAULTS = ("services", "mapper", "router")


def grace(name: str) -> float:
    """How long after the outage starts the planner may still send: a pose or a map in flight."""
    return MAP_STALE_S + MAP_GRACE_S if name in MAP_SERVICES else SEND_GRACE_S


def _sent(log: MissionLog) -> int:
    return sum(1 for _, a in log.actions if a.primitive != "STOP")


class Outages:
    """``on_running`` hook: stop each service in turn, hold it down, start it again.

    For slam and planner the outage starts at the kill. For mapper and segmenter it starts at the
    last ``map/delta`` seen (a backlog of labels may still be fused after a segmenter dies, and the
    planner rightly plans on it), and the service is held down until the map has been stale for
    long enough to see the planner stop and the motors stand still."""

    def __init__(self, names: list[str], every_actions: int = 2, sig: int = signal.SIGKILL) -> None:
        self.todo = list(names)
        self.names = list(names)
        self.every, self.sig = every_actions, sig
        self.windows: list[tuple[str, float, float, float]] = []  # (service, t_kill, t_quiet, t_restart)
        self._down: tuple[str, float] | None = None
        self._next_at = 0
        self._deltas = (0, 0.0)  # (count, time it last changed)

    def __call__(self, launcher: Launcher, log: MissionLog) -> None:
        now = time.monotonic()
        with log.lock:
            sent = _sent(log)
            ok = bool(log.poses) and log.poses[-1][3] != "lost"
            deltas = log.deltas
        if deltas != self._deltas[0]:
            self._deltas = (deltas, now)
        if self._down is None:
            if self.todo and sent >= self._next_at and ok:
                name = self.todo.pop(0)
                launcher.restart = False  # held down here; started again below
                launcher.kill(name, self.sig)
                self._down = (name, now)
            return
        name, t_kill = self._down
        quiet = max(t_kill, self._deltas[1]) if name in MAP_SERVICES else t_kill
        hold = grace(name) + MOTION_GRACE_S + 2.0
        if now - quiet >= hold or now - t_kill > 60.0:
            launcher.watch_once()  # reap it
            proc = launcher.procs[name]
            if proc.popen is not None and proc.popen.poll() is None and now - t_kill > 15.0:
                proc.popen.kill()  # a SIGTERM it did not obey within 15 s
                proc.popen.wait()
                proc.popen = None
            if proc.popen is None or proc.popen.poll() is not None:
                proc.popen = None
                launcher.start(name)
                launcher.restart = True
                self.windows.append((name, t_kill, quiet, time.monotonic()))
                self._down = None
                self._next_at = sent + self.every

    def judge(self, log: MissionLog) -> list[str]:
        """Per outage: no action sent while the service is down (after the planner had time to
        notice), robot/state says the motors stand still, and it came back within a minute."""
        failed: list[str] = []
        done = [w[0] for w in self.windows]
        if done != self.names:
            failed.append(f"not every service was stopped before the mission ended (done: {done or 'none'})")
        for name, t_kill, t_quiet, t_up in self.windows:
            notice = t_quiet + grace(name)
            with log.lock:
                sent = [(round(t - t_kill, 1), a.id) for t, a in log.actions if a.primitive != "STOP" and notice < t < t_up]
                samples = [m for t, m in log.robot if notice + MOTION_GRACE_S < t < t_up]
            if t_up - t_kill >= 60.0:
                failed.append(f"{name} down: the map never went stale ({t_quiet - t_kill:.1f} s)")
            if sent:
                failed.append(f"{name} down: actions sent {sent}")
            if not samples:
                failed.append(f"{name} down: no robot/state from the bridge")
            elif any(samples):
                failed.append(f"{name} down: the motors moved")
        if self.windows:
            with log.lock:
                after = [t for t, a in log.actions if a.primitive != "STOP" and t > self.windows[-1][3]]
            if not after:
                failed.append("nothing was sent after the last restart")
        return failed


class RouterCut:
    """``on_running`` hook: kill the router after ``warmup`` actions, start it again after
    ``hold_s`` on the same port; the bridge's ``halts`` counter (its ServiceInfo) before and after."""

    def __init__(self, warmup: int = 4, hold_s: float = 5.0) -> None:
        self.warmup, self.hold_s = warmup, hold_s
        self.t_cut = self.t_up = 0.0
        self.halts_before: int | None = None
        self.halts_after: int | None = None
        self.sent_before = 0
        self._info_stamp = 0   # the bridge's newest ServiceInfo at the cut: a count after it must be newer

    @staticmethod
    def _halts(log: MissionLog) -> tuple[int | None, int]:
        info = log.infos.get("bridge")
        value = info.stats.get("halts") if info is not None else None
        return (int(value) if isinstance(value, (int, float)) else None), (info.stamp_ns if info is not None else 0)

    def __call__(self, launcher: Launcher, log: MissionLog) -> None:
        now = time.monotonic()
        with log.lock:
            sent = _sent(log)
            ok = bool(log.poses) and log.poses[-1][3] != "lost"
            halts, stamp = self._halts(log)
        if not self.t_cut:
            if sent >= self.warmup and ok and halts is not None:
                self.halts_before, self.sent_before, self._info_stamp = halts, sent, stamp
                assert launcher.router is not None
                launcher.router.kill()
                launcher.router.wait()
                self.t_cut = time.monotonic()
            return
        if not self.t_up:
            if now - self.t_cut >= self.hold_s:
                self._restart_router(launcher)
                self.t_up = time.monotonic()
            return
        if self.halts_after is None and halts is not None and stamp > self._info_stamp:
            self.halts_after = halts

    @staticmethod
    def _restart_router(launcher: Launcher, tries: int = 10) -> None:
        """The same port again: a socket of the old router may hold it for a moment."""
        for i in range(tries):
            try:
                launcher.start_router()
                return
            except StembotError:
                if i == tries - 1:
                    raise
                time.sleep(0.5)

    def judge(self, log: MissionLog) -> list[str]:
        if not self.t_up:
            return ["the router was never cut (the mission ended first)"]
        failed = []
        if self.halts_after is None:
            failed.append("no ServiceInfo from the bridge after the router came back")
        elif self.halts_before is not None and self.halts_after <= self.halts_before:
            failed.append(f"the bridge did not halt the motors on the lost link (halts {self.halts_before} -> {self.halts_after})")
        with log.lock:
            after = [t for t, a in log.actions if a.primitive != "STOP" and t > self.t_up]
        if not after:
            failed.append("no action after the router came back: the stack did not reconnect")
        return failed


@dataclass
class FaultRun:
    """One fault run: passed only when the goal was reached and every check held."""

    fault: str
    seed: int
    passed: bool
    reached: bool
    cause: str
    failed_checks: list[str] = field(default_factory=list)
    actions: int = 0
    seconds: float = 0.0
    slam_worst_mm: float | None = None   # SLAM's largest error against the truth (None: no pose)
    out_dir: str = ""

    def describe(self) -> str:
        what = "passed" if self.passed else "; ".join(self.failed_checks) or self.cause
        slam = f"{self.slam_worst_mm:.0f} mm" if self.slam_worst_mm is not None else "-"
        return f"{self.fault} seed {self.seed}: {what} ({self.actions} actions, {self.seconds:.0f} s, SLAM worst {slam})"


def _slam_worst(log: MissionLog) -> float | None:
    with log.lock:
        errors = [float(np.linalg.norm(T[:3, 3] - log.truth[seq][1][:3, 3]))
                  for seq, _, T, state, _, _ in log.poses if state != "lost" and seq in log.truth]
    return max(errors) if errors else None


def make_hook(fault: str) -> Any:
    if fault == "services":
        return Outages(["mapper", "slam", "segmenter", "planner"])
    if fault == "mapper":
        return Outages(["mapper"], sig=signal.SIGTERM)
    if fault == "router":
        return RouterCut()
    raise ValueError(f"unknown fault {fault!r}: one of {', '.join(FAULTS)}")


def run_fault(fault: str, seed: int, out_dir: str, *, plant: str = "dracaena", climb_m: float = 0.22,
              timeout_s: float = 300.0, quiet: bool = True) -> FaultRun:
    """One mission with ``fault`` injected; every check of the fault and the goal judged."""
    hook = make_hook(fault)
    cfg = MissionConfig(plant=plant, seed=seed, climb_m=climb_m, timeout_s=timeout_s, out_dir=out_dir, quiet=quiet,
                        settings={"planner": {"horizon.map_stale_s": MAP_STALE_S}})
    t0 = time.monotonic()
    try:
        result = run_mission(cfg, on_running=hook)
    except Exception as exc:  # noqa: BLE001 - a stack that never came up is one failed run, with its cause
        return FaultRun(fault, seed, False, False, "stack_not_up", [f"{type(exc).__name__}: {exc}"],
                        seconds=time.monotonic() - t0, out_dir=out_dir)
    failed = hook.judge(result.log)
    worst = _slam_worst(result.log)
    if not result.reached:
        failed.append(f"goal not reached: {result.cause}: {result.reason}")
    else:
        with result.log.lock:
            off = final_body_error(result.mission.goal, dict(result.log.truth))
        if off is None or off > STATE_GOAL_TOLERANCE_M:
            failed.append("no true pose at the end" if off is None else f"the robot ended {off * 1000:.0f} mm from the goal")
    if fault == "services" and (worst is None or worst > MAX_SLAM_ERROR_M):
        failed.append(f"SLAM {'never tracked' if worst is None else f'{worst * 1000:.0f} mm off the truth'} "
                      f"(limit {MAX_SLAM_ERROR_M * 1000:.0f} mm)")
    return FaultRun(fault, seed, not failed, result.reached, str(result.cause), failed, result.steps,
                    result.t_end - result.t_goal_sent, None if worst is None else worst * 1000, out_dir)


def run_bench(faults: list[str], seeds: list[int], out_dir: str,
              progress: Callable[[FaultRun], None] | None = None, **kw: Any) -> list[FaultRun]:
    """Every fault over every seed, first attempts only (no retry: a retry would hide the rate)."""
    runs = []
    for fault in faults:
        for seed in seeds:
            run = run_fault(fault, seed, f"{out_dir}/{fault}/seed{seed}", **kw)
            runs.append(run)
            if progress is not None:
                progress(run)
    return runs


def summary_table(runs: list[FaultRun], *, markdown: bool = False) -> str:
    """Per fault: first-attempt passes over runs, and the failed runs' first causes."""
    rows = []
    for fault in dict.fromkeys(r.fault for r in runs):
        mine = [r for r in runs if r.fault == fault]
        passed = [r for r in mine if r.passed]
        worst = [r.slam_worst_mm for r in mine if r.slam_worst_mm is not None]
        rows.append({"fault": fault, "passed": f"{len(passed)}/{len(mine)}",
                     "median actions": int(np.median([r.actions for r in passed])) if passed else None,
                     "SLAM worst mm (max)": max(worst) if worst else None,
                     "failures": "; ".join(f"seed {r.seed}: {(r.failed_checks or [r.cause])[0]}" for r in mine if not r.passed)})
    return table(rows, floats=".1f", markdown=markdown, max_width=None if markdown else 120)
