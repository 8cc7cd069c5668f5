"""A full mission in the simulator: every service as its own process, one goal, a report.

``run_mission`` starts a router and the five services with the local launcher (the bridge in
sim mode hosts the plant, the robot and the emulated Nano), waits until the map holds the stem
the robot stands on, sends the mission's goal to the planner like an operator would, and watches
the bus until the planner reports the goal reached or gives up. While it runs it prints progress;
at the end it fetches the map snapshot and returns a ``MissionResult`` with everything the
report and ``stembot bench paper`` need.

Like an operator, the supervisor re-sends the goal when the planner stopped for a cause that
goes away (a service restarted, tracking recovered), and a few times when the planner found no
goal state on the map yet (the live map grows); it gives up otherwise or when the time limit
passes. It decides on the status's typed cause only (``app/mission_policy.py``), and the
``MissionResult`` carries the cause it ended on.

With ``MissionConfig.attach`` (``stembot demo --attach -e tcp/HOST:7447``) it starts nothing and
supervises a stack that already runs, e.g. the compose ``sim`` profile, whose services took this
mission's settings from ``mission_env`` (``stembot demo --write-env``; docs/deployment.md).
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from app.launcher import Launcher, ServiceSpec, default_services
from app.live_feed import feed_mission_state
from app.mission_policy import Decision, Limits, decide
from app.mission_settings import ServiceSettings, check_all
from app.mission_state import MissionStateTracker
from common.bus import ZenohBus
from common.errors import ConfigError, DecodeError, StembotError
from common.messages import (Action, ActionStatus, Goal, MapDelta, MapSnapshot, Plan, PlannerCause, PlannerStatus, Pose,
                             RobotState, ServiceInfo, now_ns)
from common.session import BusSettings, free_port, open_session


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
    camera_rate_hz: float = 10.0          # the D405 gives 30; 10 keeps the whole stack (rendering
                                          # included) inside two cores with room to spare
    segment_rate_hz: float = 2.0          # segmenter labels per second at most (see mission_settings)
    restart: bool = True                  # restart a service process that dies
    max_resumes: int = 20
    unmapped_retries: int = 5             # re-sends after "unreachable" because the goal is not mapped yet
    unmapped_wait_s: float = 3.0          # ... each after this long (a few map fusions at ~1 Hz)
    quiet: bool = False
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)  # service -> {config key: typed value},
                                          # over the mission's own (checked against the service's config)
    attach: BusSettings | None = None     # join a stack already running there (containers) instead of launching one
    stem_mesh: str | None = None          # an imported plant (sim.importer.load_plant) instead of the preset:
    leaf_mesh: str | None = None          #   the bridge hosts the same meshes (sim.stem_mesh, sim.leaf_mesh)
    goal: tuple[float, float, float] | None = None     # a point goal of one's own (m), instead of the mission's
    visible: tuple[float, float, float] | None = None  # a visibility target of one's own (m)
    d_tof_m: float | None = None          # d_ToF (pid.setpoint_m) override (default: the mission's, 20 mm off presets)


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
    state: MissionStateTracker = field(default_factory=MissionStateTracker)  # the line up and status print too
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
    plant: Any = None                     # the sim.plant.Plant the mission ran on (ground truth for the report)
    cause: PlannerCause = PlannerCause.NONE  # why it ended: GOAL_REACHED, the planner's final cause, or
                                             # BUDGET_EXHAUSTED for the supervisor's time limit (``reason``: text)

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_goal_sent


def decoding(cls: Any, fn: Callable[[Any], None], on_bad: Callable[[], None] | None = None):
    """A subscriber callback that hands ``fn`` each payload decoded as ``cls``; a malformed one
    is dropped (``on_bad`` counts it), so one bad message never stops the supervisor."""
    def cb(key: str, payload: bytes) -> None:
        try:
            msg = cls.decode(payload)
        except DecodeError:
            if on_bad is not None:
                on_bad()
            return
        fn(msg)
    return cb


def _subscribe(bus: ZenohBus, keys, log: MissionLog) -> list[object]:
    def bad() -> None:
        log.bad += 1

    def guard(cls, fn):
        def locked(msg) -> None:
            with log.lock:
                fn(msg, time.monotonic())
        return decoding(cls, locked, bad)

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
    return subs + feed_mission_state(bus, keys, log.state)


def build_mission(cfg: MissionConfig):
    """(plant, mission, T0): the preset plant or the imported meshes, the paper's mission or the
    given goal, and the robot's true start camera pose. Raises a StembotError (MeshImportError,
    MissionError, PlantError) with the reason on bad input, before anything is started."""
    from sim.missions import PAPER, MissionError, custom_mission, mission_for
    from sim.robot import RobotState as SimStart, SimRobot

    if cfg.goal is not None and cfg.visible is not None:
        raise MissionError("give either a point goal or a visibility target, not both")
    if (cfg.stem_mesh is None) != (cfg.leaf_mesh is None):
        raise MissionError("an imported plant needs both a stem mesh and a leaf mesh")
    if cfg.stem_mesh is not None:
        from sim.importer import load_plant

        plant = load_plant(stem_mesh=cfg.stem_mesh, leaf_mesh=cfg.leaf_mesh, name=imported_name(cfg))
        if cfg.goal is None and cfg.visible is None:
            raise MissionError("an imported plant needs a goal: a point on its stem (--goal X Y Z) "
                               "or a target to observe (--visible X Y Z)")
    else:
        from sim.plants import make_plant

        plant = make_plant(cfg.plant, seed=cfg.seed)
    if cfg.goal is not None or cfg.visible is not None:
        kind, point = ("state", cfg.goal) if cfg.goal is not None else ("visibility", cfg.visible)
        paper = PAPER.get(plant.name) if cfg.stem_mesh is None else None
        d_tof = cfg.d_tof_m if cfg.d_tof_m is not None else (paper.d_tof_mm / 1000 if paper else 0.020)
        mission = custom_mission(plant, kind, point, d_tof_m=d_tof)
    else:
        mission = paper_mission(plant, cfg.seed, cfg.climb_m, cfg.step_voxels)
        if cfg.d_tof_m is not None:
            import dataclasses

            mission = dataclasses.replace(mission, d_tof_m=cfg.d_tof_m)
    try:
        T0 = SimRobot(plant, start=SimStart(mission.start_segment, mission.start_s, mission.start_angle)).camera_pose()
    except ValueError as exc:
        raise MissionError(f"the robot cannot be put on {plant.name}: {exc}") from None
    return plant, mission, T0


_PAPER_MISSIONS: dict[tuple, Any] = {}
"""``paper_mission``'s choices per (plant, seed, climb, step): a run builds its mission several
times (the bench's check, ``run_mission``, the report) and the rule check takes seconds."""


def paper_mission(plant, seed: int, climb_m: float | None, step_voxels: float):
    """The preset's own mission (``sim.missions.mission_for``). A paper visibility mission takes the
    first target candidate that the paper's rules reach (``app.paper_rules.RuleChecker`` on the
    complete map): the paper's targets are out of view at first and then observed, so a target
    no stem state sees, or none connected to the start, is no such mission (olea seed 0)."""
    from app.paper_rules import RuleCheckConfig, RuleChecker
    from sim.missions import PAPER, mission_for

    key = (plant.name, seed, climb_m, step_voxels)
    if key not in _PAPER_MISSIONS:
        paper = PAPER.get(plant.name)
        if paper is None or paper.goal_spec != "visibility" or climb_m is not None:
            mission = mission_for(plant, climb_m=climb_m)
        else:
            checker = RuleChecker(plant, RuleCheckConfig(step_voxels=step_voxels))
            mission = mission_for(plant, climb_m=climb_m, accept=checker.reachable)
        _PAPER_MISSIONS[key] = mission
    return _PAPER_MISSIONS[key]


def add_plant_arguments(p) -> None:
    """``--stem-mesh``, ``--leaf-mesh``, ``--goal``, ``--visible``, ``--d-tof``: a lab's own plant
    and goal (``stembot demo``, ``stembot bench paper``)."""
    g = p.add_argument_group("own plant and goal (an imported scan, or a goal of one's own on a preset)")
    g.add_argument("--stem-mesh", metavar="FILE", help="the plant's stem mesh (PLY, OBJ, GLB, STL, OFF; metres, z up)")
    g.add_argument("--leaf-mesh", metavar="FILE", help="its leaf mesh (with --stem-mesh)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="a point goal on the stem (m, the plant's frame: base at the origin)")
    x.add_argument("--visible", nargs=3, type=float, metavar=("X", "Y", "Z"), help="a target to observe (m)")
    g.add_argument("--d-tof", type=float, metavar="MM", help="ToF setpoint d_ToF in mm (default: the paper's, 20 off presets)")


def plant_options(args) -> dict:
    """The ``MissionConfig`` fields that ``add_plant_arguments`` set."""
    return {"stem_mesh": args.stem_mesh, "leaf_mesh": args.leaf_mesh,
            "goal": tuple(args.goal) if args.goal else None, "visible": tuple(args.visible) if args.visible else None,
            "d_tof_m": args.d_tof / 1000.0 if args.d_tof is not None else None}


def imported_name(cfg: MissionConfig) -> str:
    """An imported plant's name: its stem mesh's file name without the suffix."""
    return os.path.splitext(os.path.basename(cfg.stem_mesh or "imported"))[0] or "imported"


def mission_settings(cfg: MissionConfig, mission, T0: np.ndarray, state_dir: str | None = None) -> dict[str, ServiceSettings]:
    """Each service's typed settings for this mission, checked against its config class (a bad
    value is a ``ConfigError`` here, before any process starts). Resume files (SLAM's pose, the
    map, the planner's goal) go to ``state_dir`` (default: the mission's ``out_dir``)."""
    from sim.missions import planner_step_voxels
    from sim.robot import RobotConfig as SimRobotConfig

    state = os.path.abspath(state_dir if state_dir is not None else cfg.out_dir)
    bridge: dict[str, Any] = {"mode": "sim", "camera.source": "sim", "sim.plant": cfg.plant,
                              "sim.seed": cfg.seed, "sim.start_segment": int(mission.start_segment),
                              "sim.start_s": float(mission.start_s), "sim.start_angle": float(mission.start_angle),
                              "pid.setpoint_m": float(mission.d_tof_m), "actions.settle_s": float(cfg.settle_s),
                              "camera.rate_hz": float(cfg.camera_rate_hz)}
    if cfg.stem_mesh and cfg.leaf_mesh:
        bridge.update({"sim.stem_mesh": os.path.abspath(cfg.stem_mesh), "sim.leaf_mesh": os.path.abspath(cfg.leaf_mesh)})
    settings = {
        "slam": ServiceSettings("slam", {
            # SLAM's world frame is the plant's: T0 is where the robot was put, at the simulated
            # robot's initial pitch; SLAM pitches it to the pitch its ToF measures at the first
            # frame (docs/slam.md, "The start pose"), since any tilt there turns the whole trajectory.
            "initial_pose": tuple(float(v) for v in np.asarray(T0).ravel()),
            "start.nominal_pitch_rad": float(SimRobotConfig().initial_pitch),
            "resume_file": os.path.join(state, "slam-resume.json")}),
        # The geometric segmenter takes ~0.3 s a frame; left at its 5 Hz cap it labels without a
        # pause and holds a whole core, and SLAM, starved, processed a third of the frames: the
        # turns between them outgrew its registration. The mapper fuses at ~1 Hz (the paper's
        # rate) whatever the segmenter does beyond that.
        "segmenter": ServiceSettings("segmenter", {"max_rate_hz": float(cfg.segment_rate_hz)}),
        "mapper": ServiceSettings("mapper", {"resume_file": os.path.join(state, "mapper-map.bin")}),
        # A live map is sparser than the ground-truth maps the planner's defaults were tuned on:
        # a 2.5-voxel step (7.5 mm at 3 mm) leaves a voxel whose neighbour was never observed,
        # and 0.5 s at the robot's 15 mm/s full speed covers it. UP/DOWN scale with the paper's
        # delta_l per plant (Ficus: 0.2 mm, twice the others'; sim.missions.planner_step_voxels).
        "planner": ServiceSettings("planner", {
            "resume_file": os.path.join(state, "planner-goal.bin"),
            "horizon.action_duration_s": float(cfg.motion_s),
            "search.delta_l_voxels": float(f"{planner_step_voxels(mission, cfg.step_voxels):g}"),
            "search.delta_a_voxels": float(cfg.step_voxels)}),
        "bridge": ServiceSettings("bridge", bridge),
    }
    for name, more in cfg.settings.items():
        if name not in settings:
            raise ConfigError(f"mission settings for {name!r}: no such service; known: {', '.join(settings)}")
        settings[name].update(dict(more))
    check_all(settings)
    return settings


def mission_services(cfg: MissionConfig, mission, T0: np.ndarray) -> list[ServiceSpec]:
    """The launcher's specs of the five services, each with this mission's settings as flags."""
    settings = mission_settings(cfg, mission, T0)
    specs = default_services(None)
    for s in specs:
        s.args = [*s.args, *settings[s.name].launcher_args()]
    return specs


class AttachedStack:
    """Stands in for the ``Launcher`` when the services already run elsewhere (``docker compose
    --profile sim``, a rig): nothing to start, watch or stop; ``procs`` names the services whose
    liveliness the mission waits for. Their settings come from ``mission_env``."""

    SERVICES = ("slam", "segmenter", "mapper", "planner", "bridge")

    def __init__(self, settings: BusSettings) -> None:
        self.endpoint = ",".join(settings.connect) or "(configured endpoints)"
        self.procs: dict[str, None] = dict.fromkeys(self.SERVICES)
        self.events: list[str] = []

    def start_all(self) -> None:
        pass

    def watch_once(self) -> None:
        pass

    def __enter__(self) -> "AttachedStack":
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def mission_env(cfg: MissionConfig, state_dir: str = "/var/lib/stembot") -> dict[str, str]:
    """The services' settings for this mission as ``STEMBOT_<SERVICE>_<FIELD>`` variables (the same
    typed settings the launcher passes as flags), for a stack the launcher does not start: the
    compose ``sim`` profile writes them with ``stembot demo --write-env`` and every container's
    entrypoint reads them. Resume files go to ``state_dir`` inside the containers (a volume each)."""
    plant, mission, T0 = build_mission(cfg)
    env: dict[str, str] = {}
    for settings in mission_settings(cfg, mission, T0, state_dir=state_dir).values():
        env.update(settings.env_vars())
    return env


def _say(cfg: MissionConfig, text: str) -> None:
    if not cfg.quiet:
        print(f"[mission {time.strftime('%H:%M:%S')}] {text}", flush=True)


def wait_for_stack(launcher: Launcher | AttachedStack, bus: ZenohBus, keys: Any, log: MissionLog, cfg: MissionConfig) -> None:
    """Block until every service is alive, poses flow and a map lies under the robot: a goal sent
    earlier would meet a planner with nothing to plan on. Raises after ``cfg.startup_timeout_s``."""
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


def put_when_matched(pub: Any, payload: bytes, wait_s: float = 2.0) -> None:
    """Put ``payload`` once a subscriber matches (waiting at most ``wait_s``): a goal put before
    Zenoh has a route to the planner is lost, not queued."""
    for _ in range(int(round(wait_s / 0.05))):
        if pub.matching():
            break
        time.sleep(0.05)
    pub.put(payload)


class GoalStatuses:
    """The planner's statuses of one goal, each taken once (the planner repeats its status)."""

    def __init__(self, goal_id: str) -> None:
        self.goal_id = goal_id
        self._seen = 0
        self._handled: set[tuple[str, int, str]] = set()

    def take(self, log: MissionLog) -> list[PlannerStatus]:
        """The statuses logged since the last call; call with ``log.lock`` held."""
        new = []
        for _, s in log.planner[self._seen:]:
            key = (s.goal_id, s.stamp_ns, s.state)
            if s.goal_id == self.goal_id and key not in self._handled:
                self._handled.add(key)
                new.append(s)
        self._seen = len(log.planner)
        return new


def run_mission(cfg: MissionConfig, *, on_running: Callable[[Launcher, MissionLog], None] | None = None) -> MissionResult:
    """Run one mission; ``on_running`` is called once per second while the goal is active
    (fault-injection tests kill services from there)."""
    plant, mission, T0 = build_mission(cfg)
    specs = mission_services(cfg, mission, T0) if cfg.attach is None else []  # settings checked before anything starts
    os.makedirs(cfg.out_dir, exist_ok=True)
    for name in ("slam-resume.json", "slam-resume.json.map.npz", "mapper-map.bin", "planner-goal.bin"):
        stale = os.path.join(cfg.out_dir, name)
        if os.path.exists(stale):
            os.remove(stale)  # a new mission starts from the robot's true start, not an old run's end
    port = cfg.port or free_port()
    launcher = AttachedStack(cfg.attach) if cfg.attach is not None else Launcher(
        specs, listen=f"tcp/127.0.0.1:{port}", restart=cfg.restart,
        log_dir=os.path.join(cfg.out_dir, "logs"), env={"STEMBOT_LOG": os.environ.get("STEMBOT_LOG", "INFO")})
    _say(cfg, mission.describe())
    log = MissionLog()
    events: list[str] = []
    snapshot: MapSnapshot | None = None
    reached, reason, steps, cause = False, "", 0, PlannerCause.NONE
    t_goal = t_end = time.monotonic()
    with launcher:
        launcher.start_all()
        _say(cfg, f"router on {launcher.endpoint}; services: {', '.join(launcher.procs)}; logs in {cfg.out_dir}/logs")
        settings = cfg.attach or BusSettings(mode="client", connect=[launcher.endpoint], multicast=False)
        with open_session(settings) as session:
            bus = ZenohBus(session)
            keys = settings.keys
            subs = _subscribe(bus, keys, log)
            goal_pub = bus.publisher(keys.topic("planner/goal"), "command")
            wait_for_stack(launcher, bus, keys, log, cfg)
            goal = Goal(id=f"mission-{uuid.uuid4().hex[:6]}", kind=mission.goal_kind, point=np.asarray(mission.goal, float),
                        stamp_ns=now_ns())

            def send_goal() -> None:
                put_when_matched(goal_pub, goal.encode())

            send_goal()
            t_goal = time.monotonic()
            resumes, retries, last_print = 0, 0, 0.0
            statuses = GoalStatuses(goal.id)
            while True:
                launcher.watch_once()
                now = time.monotonic()
                with log.lock:
                    new = statuses.take(log)
                    steps = sum(1 for _, a in log.actions if a.primitive != "STOP")
                limits = Limits(cfg.max_resumes, cfg.unmapped_retries)
                for st in new:
                    decision = decide(st, resumes, retries, limits)
                    if decision == Decision.REACHED:
                        reached, reason, cause = True, st.reason or "goal reached", PlannerCause.GOAL_REACHED
                    elif decision == Decision.RESEND_WHEN_MAPPED:
                        retries += 1
                        events.append(f"{now - t_goal:6.1f} s planner: {st.cause}: {st.reason}; goal re-sent in "
                                      f"{cfg.unmapped_wait_s:g} s, when the map has grown ({retries}/{cfg.unmapped_retries})")
                        _say(cfg, events[-1].strip())
                        time.sleep(cfg.unmapped_wait_s)
                        goal.stamp_ns = now_ns()
                        send_goal()
                    elif decision == Decision.RESEND:
                        resumes += 1
                        events.append(f"{now - t_goal:6.1f} s planner stopped ({st.cause}: {st.reason}); goal re-sent")
                        _say(cfg, events[-1].strip())
                        time.sleep(1.0)
                        goal.stamp_ns = now_ns()
                        send_goal()
                    elif decision == Decision.GIVE_UP:
                        cause = PlannerCause(st.cause)
                        again = f" (after {retries} re-sends)" if st.state == "unreachable" and retries else ""
                        reason = f"{st.state}: {st.reason}{again}"
                if reached or reason:
                    break
                if now - t_goal > cfg.timeout_s:
                    reason = f"timeout: goal not reached within {cfg.timeout_s:.0f} s"
                    cause = PlannerCause.BUDGET_EXHAUSTED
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
            replies = bus.get(keys.topic("map/snapshot"), timeout=30.0)  # a loaded machine answers late
            for _, payload in replies:
                try:
                    snapshot = MapSnapshot.decode(payload)
                except DecodeError as exc:
                    events.append(f"bad snapshot: {exc}")
            if snapshot is None:
                events.append("no map snapshot from the mapper within 30 s: no Chamfer figures")
            for s in subs:
                s.undeclare()  # type: ignore[attr-defined]
    return MissionResult(reached, reason, mission, log, snapshot, t_goal, t_end, steps, events, cfg.out_dir, plant,
                         cause=cause)


def progress_line(log: MissionLog, mission, elapsed: float) -> str:
    """Elapsed time and actions, the shared mission-state line (``app/mission_state.py``, as in
    ``stembot up`` and ``stembot status``), then what only the simulator knows: the distance to
    the goal from the true pose, and how much of the time the robot moved."""
    with log.lock:
        last_truth = log.truth[max(log.truth)][1] if log.truth else None
        steps = sum(1 for _, a in log.actions if a.primitive != "STOP")
    dist = ""
    if last_truth is not None and mission.goal_kind == "state":
        from sim.robot import default_T_body_camera
        body = last_truth @ np.linalg.inv(default_T_body_camera())
        dist = f", {np.linalg.norm(body[:3, 3] - mission.goal) * 1000:.0f} mm to the goal"
    elif last_truth is not None:
        dist = f", target {np.linalg.norm(last_truth[:3, 3] - mission.goal) * 1000:.0f} mm from the camera"
    return f"{elapsed:5.0f} s: {steps} actions, {log.state.line()}{dist}, moving {moving_fraction(log):.0%}"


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
