"""A full mission in the simulator: every service as its own process, one goal, a report.

``run_mission`` starts a router and the five services with the local launcher (the bridge in
sim mode hosts the plant, the robot and the emulated Nano), waits until the map holds the stem
the robot stands on, sends the mission's goal to the planner like an operator would, and watches
the bus until the planner reports the goal reached or gives up. While it runs it prints progress;
at the end it fetches the map snapshot and returns a ``MissionResult`` with everything the
report and ``stembot bench paper`` need.

Like an operator, the supervisor re-sends the goal when the planner stopped for a reason that
goes away (a service restarted, tracking recovered); it gives up on "unreachable" or when the
time limit passes.
"""

from __future__ import annotations

import json
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from cli.launcher import Launcher, ServiceSpec, default_services
from common.bus import ZenohBus
from common.errors import DecodeError, StembotError
from common.messages import (Action, ActionStatus, Goal, MapDelta, MapSnapshot, Plan, PlannerStatus, Pose, RobotState,
                             ServiceInfo, now_ns)
from common.session import BusSettings, free_port, open_session

RECOVERABLE = ("map stale", "tracking lost", "action failed", "start not on the map")


@dataclass
class MissionConfig:
    """Settings of one simulated mission."""

    plant: str = "dracaena"
    seed: int = 0
    climb_m: float | None = None          # state goals: how far up the stem (default: the mission's)
    timeout_s: float = 480.0              # give up after this long (from the goal being sent)
    startup_timeout_s: float = 90.0       # services up, first pose and first map
    out_dir: str = "out/demo"
    port: int = 0                         # router port (0: a free one on loopback)
    settle_s: float = 0.0                 # bridge settle interval after each motion (paper: 1 s)
    motion_s: float = 0.5                 # duration of each action (paper: ~300 ms)
    step_voxels: float = 2.5              # planner step (UP/DOWN and LEFT/RIGHT) in map voxels
    camera_rate_hz: float = 15.0
    restart: bool = True                  # restart a service process that dies
    max_resumes: int = 20
    quiet: bool = False
    extra_args: dict[str, list[str]] = field(default_factory=dict)  # service -> extra CLI args


@dataclass
class MissionLog:
    """Everything the supervisor saw on the bus (thread-safe appends from zenoh callbacks)."""

    poses: list[tuple[int, int, np.ndarray, str, float, float]] = field(default_factory=list)  # seq, stamp, T, state, latency, t
    truth: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)            # seq -> (stamp, T)
    actions: list[tuple[float, Action]] = field(default_factory=list)
    statuses: list[tuple[float, ActionStatus]] = field(default_factory=list)
    planner: list[tuple[float, PlannerStatus]] = field(default_factory=list)
    robot: list[tuple[float, bool]] = field(default_factory=list)                      # (t, moving)
    plans: list[tuple[float, Plan]] = field(default_factory=list)
    infos: dict[str, ServiceInfo] = field(default_factory=dict)
    map_voxels: int = 0
    deltas: int = 0
    bad: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class MissionResult:
    reached: bool
    reason: str
    mission: Any
    log: MissionLog
    snapshot: MapSnapshot | None
    t_goal_sent: float
    t_end: float
    steps: int
    events: list[str]
    out_dir: str

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_goal_sent


def _subscribe(bus: ZenohBus, keys, log: MissionLog) -> list[object]:
    def guard(cls, fn):
        def cb(key: str, payload: bytes) -> None:
            try:
                msg = cls.decode(payload)
            except DecodeError:
                log.bad += 1
                return
            with log.lock:
                fn(msg, time.monotonic())
        return cb

    subs = [
        bus.subscribe(keys.topic("slam/pose"), guard(Pose, lambda m, t: log.poses.append(
            (m.seq, m.stamp_ns, np.array(m.T_world_camera), m.state, m.latency_ms, t)))),
        bus.subscribe(keys.topic("sim/truth"), guard(Pose, lambda m, t: log.truth.__setitem__(
            m.seq, (m.stamp_ns, np.array(m.T_world_camera))))),
        bus.subscribe(keys.topic("cmd/action"), guard(Action, lambda m, t: log.actions.append((t, m)))),
        bus.subscribe(keys.topic("cmd/status"), guard(ActionStatus, lambda m, t: log.statuses.append((t, m)))),
        bus.subscribe(keys.topic("planner/status"), guard(PlannerStatus, lambda m, t: log.planner.append((t, m)))),
        bus.subscribe(keys.topic("planner/plan"), guard(Plan, lambda m, t: log.plans.append((t, m)))),
        bus.subscribe(keys.topic("robot/state"), guard(RobotState, lambda m, t: log.robot.append((t, m.moving)))),
        bus.subscribe(keys.info_all, guard(ServiceInfo, lambda m, t: log.infos.__setitem__(m.name, m))),
    ]

    def on_delta(m: MapDelta, t: float) -> None:
        log.deltas += 1
        log.map_voxels = len(m.keys) if m.full else max(log.map_voxels, len(m.keys))
    subs.append(bus.subscribe(keys.topic("map/delta"), guard(MapDelta, on_delta)))
    return subs


def mission_services(cfg: MissionConfig, mission, T0: np.ndarray) -> list[ServiceSpec]:
    specs = default_services(cfg.plant)
    extra = {
        "bridge": ["--set", f"sim.seed={cfg.seed}", "--set", f"sim.start_segment={mission.start_segment}",
                   "--set", f"sim.start_s={mission.start_s}", "--set", f"sim.start_angle={mission.start_angle}",
                   "--set", f"pid.setpoint_m={mission.d_tof_m}", "--set", f"actions.settle_s={cfg.settle_s}",
                   "--set", f"camera.rate_hz={cfg.camera_rate_hz}"],
        "slam": ["--set", "initial_pose=" + json.dumps([float(v) for v in T0.ravel()]),
                 "--set", f"resume_file={os.path.abspath(os.path.join(cfg.out_dir, 'slam-resume.json'))}"],
        # A live map is sparser than the ground-truth maps the planner's defaults were tuned on:
        # a 2.5-voxel step (7.5 mm at 3 mm) leaves a voxel whose neighbour was never observed,
        # and 0.5 s at the robot's 15 mm/s full speed covers it.
        "planner": ["--set", f"horizon.action_duration_s={cfg.motion_s}",
                    "--set", f"search.delta_l_voxels={cfg.step_voxels}", "--set", f"search.delta_a_voxels={cfg.step_voxels}"],
    }
    for s in specs:
        s.args = [*s.args, *extra.get(s.name, []), *cfg.extra_args.get(s.name, [])]
    return specs


def _say(cfg: MissionConfig, text: str) -> None:
    if not cfg.quiet:
        print(f"[mission {time.strftime('%H:%M:%S')}] {text}", flush=True)


def run_mission(cfg: MissionConfig, *, on_running: Callable[[Launcher, MissionLog], None] | None = None) -> MissionResult:
    """Run one mission; ``on_running`` is called once per second while the goal is active
    (fault-injection tests kill services from there)."""
    from sim.missions import mission_for
    from sim.plants import make_plant
    from sim.robot import RobotState as SimStart, SimRobot

    plant = make_plant(cfg.plant, seed=cfg.seed)
    mission = mission_for(plant, climb_m=cfg.climb_m)
    T0 = SimRobot(plant, start=SimStart(mission.start_segment, mission.start_s, mission.start_angle)).camera_pose()
    os.makedirs(cfg.out_dir, exist_ok=True)
    stale = os.path.join(cfg.out_dir, "slam-resume.json")
    if os.path.exists(stale):
        os.remove(stale)  # a new mission starts from the robot's true start, not an old run's end
    port = cfg.port or free_port()
    launcher = Launcher(mission_services(cfg, mission, T0), listen=f"tcp/127.0.0.1:{port}", restart=cfg.restart,
                        log_dir=os.path.join(cfg.out_dir, "logs"),
                        env={"STEMBOT_LOG": os.environ.get("STEMBOT_LOG", "INFO")})
    _say(cfg, mission.describe())
    log = MissionLog()
    events: list[str] = []
    snapshot: MapSnapshot | None = None
    reached, reason, steps = False, "", 0
    t_goal = t_end = time.monotonic()
    with launcher:
        launcher.start_all()
        _say(cfg, f"router on tcp/127.0.0.1:{port}; services: {', '.join(launcher.procs)}; logs in {cfg.out_dir}/logs")
        settings = BusSettings(mode="client", connect=[launcher.endpoint], multicast=False)
        with open_session(settings) as session:
            bus = ZenohBus(session)
            keys = settings.keys
            subs = _subscribe(bus, keys, log)
            goal_pub = bus.publisher(keys.topic("planner/goal"), "command")
            # -- wait for the stack: everyone alive, poses flowing, a map under the robot ---------
            t_start = time.monotonic()
            while True:
                launcher.watch_once()
                alive = {k.rsplit("/", 1)[-1] for k in bus.alive(keys.alive_all, timeout=0.5)}
                with log.lock:
                    ready = len(log.poses) > 0 and log.map_voxels > 0
                if alive >= set(launcher.procs) and ready:
                    break
                if time.monotonic() - t_start > cfg.startup_timeout_s:
                    missing = sorted(set(launcher.procs) - alive)
                    raise StembotError(f"the stack did not come up within {cfg.startup_timeout_s:.0f} s "
                                       f"(not alive: {', '.join(missing) or 'none'}; poses: {len(log.poses)}, "
                                       f"map voxels: {log.map_voxels}); see {cfg.out_dir}/logs")
                time.sleep(0.5)
            _say(cfg, f"stack up in {time.monotonic() - t_start:.1f} s; map has {log.map_voxels} voxels")
            goal = Goal(id=f"mission-{uuid.uuid4().hex[:6]}", kind=mission.goal_kind, point=np.asarray(mission.goal, float),
                        stamp_ns=now_ns())

            def send_goal() -> None:
                for _ in range(40):
                    if goal_pub.matching():
                        break
                    time.sleep(0.05)
                goal_pub.put(goal.encode())

            send_goal()
            t_goal = time.monotonic()
            resumes, last_print, seen = 0, 0.0, 0
            while True:
                launcher.watch_once()
                now = time.monotonic()
                with log.lock:
                    new = [s for _, s in log.planner[seen:] if s.goal_id == goal.id]
                    seen = len(log.planner)
                    steps = sum(1 for _, a in log.actions if a.primitive != "STOP")
                for st in new:
                    if st.state == "reached":
                        reached, reason = True, st.reason or "goal reached"
                    elif st.state == "unreachable":
                        reason = f"unreachable: {st.reason}"
                    elif st.state == "stopped":
                        if any(r in st.reason for r in RECOVERABLE) and resumes < cfg.max_resumes:
                            resumes += 1
                            events.append(f"{now - t_goal:6.1f} s planner stopped ({st.reason}); goal re-sent")
                            _say(cfg, events[-1].strip())
                            time.sleep(1.0)
                            goal.stamp_ns = now_ns()
                            send_goal()
                        else:
                            reason = f"stopped: {st.reason}"
                if reached or reason:
                    break
                if now - t_goal > cfg.timeout_s:
                    reason = f"timeout: goal not reached within {cfg.timeout_s:.0f} s"
                    break
                if on_running is not None:
                    on_running(launcher, log)
                if now - last_print >= 5.0:
                    last_print = now
                    _say(cfg, progress_line(log, mission, now - t_goal))
                time.sleep(0.2)
            t_end = time.monotonic()
            events.extend(launcher.events)
            _say(cfg, ("REACHED: " if reached else "NOT REACHED: ") + (reason or ""))
            replies = bus.get(keys.topic("map/snapshot"), timeout=10.0)
            for _, payload in replies:
                try:
                    snapshot = MapSnapshot.decode(payload)
                except DecodeError as exc:
                    events.append(f"bad snapshot: {exc}")
            for s in subs:
                s.undeclare()  # type: ignore[attr-defined]
    return MissionResult(reached, reason, mission, log, snapshot, t_goal, t_end, steps, events, cfg.out_dir)


def progress_line(log: MissionLog, mission, elapsed: float) -> str:
    with log.lock:
        last_truth = log.truth[max(log.truth)][1] if log.truth else None
        pose = log.poses[-1] if log.poses else None
        steps = sum(1 for _, a in log.actions if a.primitive != "STOP")
        state = log.planner[-1][1].state if log.planner else "?"
    dist = ""
    if last_truth is not None and mission.goal_kind == "state":
        from sim.robot import default_T_body_camera
        body = last_truth @ np.linalg.inv(default_T_body_camera())
        dist = f", {np.linalg.norm(body[:3, 3] - mission.goal) * 1000:.0f} mm to the goal"
    slam = f", slam {pose[3]}" if pose else ""
    return f"{elapsed:5.0f} s: {steps} actions, planner {state}{slam}{dist}, moving {moving_fraction(log):.0%}"


def moving_fraction(log: MissionLog, t0: float | None = None, t1: float | None = None) -> float:
    """Fraction of time the bridge reported the motors moving, from its robot/state samples."""
    with log.lock:
        samples = [(t, m) for t, m in log.robot if (t0 is None or t >= t0) and (t1 is None or t <= t1)]
    if len(samples) < 2:
        return 0.0
    t = np.array([s[0] for s in samples])
    m = np.array([s[1] for s in samples], float)
    dt = np.diff(t)
    return float((m[:-1] * dt).sum() / max(dt.sum(), 1e-9))
