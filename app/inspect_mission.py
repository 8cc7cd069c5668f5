"""An inspection mission in the simulator: find the pests on a plant (issue 25 point 4).

The stack of a point-goal mission (``app/mission.py``: its plant, start, settings and map wait)
plus the pest detector, with the bridge's simulated plant carrying pests drawn by ``pests``
(groups per dm^2 of leaf) and ``pest_seed``. Then one of two strategies runs until its time
budget:

* ``planner``: the planner gets an ``inspect`` goal and picks its own views; the mission ends on
  the planner's typed cause (``coverage_reached``, ``budget_exhausted``, ``no_goal_state`` after
  the re-sends a growing map allows, as ``app/mission_policy.py`` decides);
* ``baseline``: the best simple strategy, an operator's fixed routine: climb ``turn_every_m``, turn
  a full circle round the stem in ``turn_step_rad`` steps, repeat (``app/inspect_baseline.py``);
  it ends on the budget.

While it runs the supervisor keeps what the report needs beyond a mission's log: every
``semantics/pests`` message with its arrival time (recall against time), the seqs of the frames
the detector processed (which pests the camera could have found: the simulator's truth), and a
JPEG of each frame that had detections (the gallery crops).
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.inspect_baseline import BaselineConfig, BaselineRoutine
from app.launcher import Launcher, default_services
from app.mission import (GoalStatuses, MissionConfig, MissionLog, MissionResult, _say, _subscribe, build_mission, mission_settings,
                         decoding, put_when_matched, wait_for_stack)
from app.mission_policy import Decision, Limits, decide
from app.mission_settings import ServiceSettings, check_all
from common.bus import ZenohBus
from common.errors import DecodeError, StembotError
from common.messages import Detections, Frame, Goal, MapSnapshot, PlannerCause, Pests, now_ns
from common.session import BusSettings, free_port, open_session

STRATEGIES = ("planner", "baseline")
KEEP_FRAMES = 40  # recent frames' JPEGs held until their detections arrive (4 s at 10 Hz)


@dataclass
class InspectMissionConfig:
    """One inspection mission: the plant and stack (``mission``), the pests, the strategy and
    the goal's region, coverage target and time budget (seconds from the goal)."""

    mission: MissionConfig = field(default_factory=lambda: MissionConfig(out_dir="out/inspect"))
    pests: float = 2.0                    # groups per dm^2 of leaf (sim/pests.py)
    pest_seed: int | None = None          # None: the plant's seed
    strategy: str = "planner"
    region: tuple[float, ...] | None = None  # xmin, ymin, zmin, xmax, ymax, zmax (m); None: the whole plant
    coverage: float = 0.0                 # 0: the planner's default target
    budget_s: float = 240.0
    detector_rate_hz: float = 2.0         # frames the detector looks at per second (CPU: SLAM comes first)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise StembotError(f"inspection strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if not self.pests >= 0:
            raise StembotError(f"pest density must be >= 0 groups per dm^2, got {self.pests}")
        if self.region is not None and len(self.region) != 6:
            raise StembotError("an inspection region is six numbers: xmin ymin zmin xmax ymax zmax")
        if not self.budget_s > 0:
            raise StembotError(f"the time budget must be > 0 s, got {self.budget_s}")

    @property
    def seed_of_pests(self) -> int:
        return self.mission.seed if self.pest_seed is None else int(self.pest_seed)


@dataclass
class InspectLog:
    """What the inspection adds to the mission's log (appended from Zenoh callbacks)."""

    pests: list[tuple[float, Pests]] = field(default_factory=list)       # (t, message)
    detected_seqs: list[int] = field(default_factory=list)               # frames the detector processed
    detections: dict[int, Detections] = field(default_factory=dict)      # seq -> message (with detections)
    jpegs: dict[int, bytes] = field(default_factory=dict)                # seq -> RGB frame (JPEG), with detections
    recent: dict[int, bytes] = field(default_factory=dict)               # the last KEEP_FRAMES frames
    intrinsics: Any = None                                               # the detector's frames' camera
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class InspectionResult:
    """A mission's result (trajectory, map, actions) and the inspection's own record."""

    mission: MissionResult
    config: InspectMissionConfig
    log: InspectLog
    plant: Any                            # the plant with its pests (the truth)
    figures: Any = None                   # app.inspect_figures.InspectionFigures, once the report computed them

    @property
    def final_pests(self) -> Pests | None:
        with self.log.lock:
            return self.log.pests[-1][1] if self.log.pests else None


def inspection_settings(cfg: InspectMissionConfig, mission, T0: np.ndarray) -> dict[str, ServiceSettings]:
    """The point-goal mission's settings, the bridge's pests, and the detector's (all checked)."""
    settings = mission_settings(cfg.mission, mission, T0)
    settings["bridge"].update({"sim.pests": float(cfg.pests), "sim.pest_seed": int(cfg.seed_of_pests)})
    settings["detector"] = ServiceSettings("detector", {"max_rate_hz": float(cfg.detector_rate_hz)})
    settings["detector"].update(dict(cfg.mission.settings.get("detector", {})))
    check_all(settings)
    return settings


def truth_plant(cfg: InspectMissionConfig, plant):
    """The mission's plant with the pests the bridge draws (same density and seed)."""
    from sim.pests import PestConfig, with_pests

    return with_pests(plant, PestConfig(density=float(cfg.pests), seed=cfg.seed_of_pests)) if cfg.pests else plant


def inspect_goal(cfg: InspectMissionConfig) -> Goal:
    return Goal(id=f"inspect-{uuid.uuid4().hex[:6]}", kind="inspect", point=np.zeros(3),
                region=None if cfg.region is None else np.asarray(cfg.region, float),
                coverage=float(cfg.coverage), budget_s=float(cfg.budget_s), stamp_ns=now_ns())


def _subscribe_inspection(bus: ZenohBus, keys, ilog: InspectLog) -> list[object]:
    import cv2

    def on_frame(f: Frame) -> None:
        if f.rgb is None:
            return
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(f.rgb), cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, 92])
        if ok:
            with ilog.lock:
                ilog.recent[f.seq] = jpg.tobytes()
                for s in sorted(ilog.recent)[:-KEEP_FRAMES]:
                    del ilog.recent[s]

    def on_detections(d: Detections) -> None:
        with ilog.lock:
            ilog.detected_seqs.append(d.seq)
            ilog.intrinsics = d.intrinsics
            if d.detections:
                ilog.detections[d.seq] = d
                if d.seq in ilog.recent:
                    ilog.jpegs[d.seq] = ilog.recent[d.seq]

    def on_pests(p: Pests) -> None:
        with ilog.lock:
            ilog.pests.append((time.monotonic(), p))

    return [bus.subscribe(keys.topic("camera/rgbd"), decoding(Frame, on_frame)),
            bus.subscribe(keys.topic("semantics/detections"), decoding(Detections, on_detections)),
            bus.subscribe(keys.topic("semantics/pests"), decoding(Pests, on_pests))]


def run_inspection(cfg: InspectMissionConfig) -> InspectionResult:
    """Run one inspection mission (the stack started and stopped here)."""
    mcfg = cfg.mission
    plant, mission, T0 = build_mission(mcfg)
    settings = inspection_settings(cfg, mission, T0)  # checked before anything starts
    specs = default_services(None, detector=True)
    for s in specs:
        s.args = [*s.args, *settings[s.name].launcher_args()]
    os.makedirs(mcfg.out_dir, exist_ok=True)
    for name in ("slam-resume.json", "slam-resume.json.map.npz", "mapper-map.bin", "planner-goal.bin"):
        stale = os.path.join(mcfg.out_dir, name)
        if os.path.exists(stale):
            os.remove(stale)
    port = mcfg.port or free_port()
    launcher = Launcher(specs, listen=f"tcp/127.0.0.1:{port}", restart=mcfg.restart,
                        log_dir=os.path.join(mcfg.out_dir, "logs"),
                        env={"STEMBOT_LOG": os.environ.get("STEMBOT_LOG", "INFO")})
    _say(mcfg, f"inspection of {plant.name} (seed {mcfg.seed}), pests {cfg.pests:g}/dm^2 (seed {cfg.seed_of_pests}), "
               f"strategy {cfg.strategy}, budget {cfg.budget_s:g} s")
    log, ilog = MissionLog(), InspectLog()
    events: list[str] = []
    snapshot: MapSnapshot | None = None
    reached, reason, cause = False, "", PlannerCause.NONE
    t_goal = t_end = time.monotonic()
    with launcher:
        launcher.start_all()
        bus_settings = BusSettings(mode="client", connect=[launcher.endpoint], multicast=False)
        with open_session(bus_settings) as session:
            bus = ZenohBus(session)
            keys = bus_settings.keys
            subs = _subscribe(bus, keys, log) + _subscribe_inspection(bus, keys, ilog)
            wait_for_stack(launcher, bus, keys, log, mcfg)
            t_goal = time.monotonic()
            if cfg.strategy == "planner":
                reached, reason, cause = _run_planner(cfg, launcher, bus, keys, log, events)
            else:
                routine = BaselineRoutine(cfg.baseline, _stem_radius(plant, mission))
                reason, cause = routine.run(bus, keys, log, cfg.budget_s, launcher.watch_once,
                                            lambda text: _say(mcfg, text))
            t_end = time.monotonic()
            events.extend(launcher.events)
            _say(mcfg, f"END: {cause.value}: {reason}")
            time.sleep(2.0)  # the detector's last fusions and its 1 s pests repeat
            for _, payload in bus.get(keys.topic("map/snapshot"), timeout=30.0):
                try:
                    snapshot = MapSnapshot.decode(payload)
                except DecodeError as exc:
                    events.append(f"bad snapshot: {exc}")
            for s in subs:
                s.undeclare()  # type: ignore[attr-defined]
    steps = sum(1 for _, a in log.actions if a.primitive != "STOP")
    result = MissionResult(reached, reason, mission, log, snapshot, t_goal, t_end, steps, events, mcfg.out_dir,
                           plant, cause=cause)
    return InspectionResult(result, cfg, ilog, truth_plant(cfg, plant))


def _run_planner(cfg: InspectMissionConfig, launcher, bus: ZenohBus, keys, log: MissionLog,
                 events: list[str]) -> tuple[bool, str, PlannerCause]:
    """Send the inspect goal and follow the planner's status until a typed end (or the budget
    plus a grace, should the planner fall silent)."""
    mcfg = cfg.mission
    goal = inspect_goal(cfg)
    pub = bus.publisher(keys.topic("planner/goal"), "command")

    def send() -> None:
        put_when_matched(pub, goal.encode())

    send()
    t0 = time.monotonic()
    resumes = retries = 0
    statuses = GoalStatuses(goal.id)
    limits = Limits(mcfg.max_resumes, mcfg.unmapped_retries)
    last_print = 0.0
    while True:
        launcher.watch_once()
        now = time.monotonic()
        with log.lock:
            new = statuses.take(log)
        for st in new:
            decision = decide(st, resumes, retries, limits)
            if decision == Decision.REACHED:
                return True, st.reason or "coverage reached", PlannerCause(st.cause)
            if decision in (Decision.RESEND, Decision.RESEND_WHEN_MAPPED):
                if decision == Decision.RESEND:
                    resumes += 1
                else:
                    retries += 1
                events.append(f"{now - t0:6.1f} s planner {st.state} ({st.cause}: {st.reason}); goal re-sent")
                _say(mcfg, events[-1].strip())
                time.sleep(mcfg.unmapped_wait_s if decision == Decision.RESEND_WHEN_MAPPED else 1.0)
                goal.stamp_ns = now_ns()  # the same id: the planner keeps its coverage book and its clock
                send()
            elif decision == Decision.GIVE_UP:
                return False, f"{st.state}: {st.reason}", PlannerCause(st.cause)
        if now - t0 > cfg.budget_s + 30.0:
            return False, f"the planner did not end the goal within its budget of {cfg.budget_s:g} s", \
                PlannerCause.BUDGET_EXHAUSTED
        if now - last_print >= 10.0:
            last_print = now
            cov = (log.infos.get("planner").stats.get("coverage") if log.infos.get("planner") else None)
            _say(mcfg, f"{now - t0:5.0f} s: {sum(1 for _, a in log.actions if a.primitive != 'STOP')} actions, "
                       f"planner coverage {cov}, {log.state.line()}")
        time.sleep(0.2)


def _stem_radius(plant, mission) -> float:
    """The stem's radius where the robot starts (the baseline's turns are timed for it, as the
    planner times its own for the stem it mapped)."""
    if plant.skeleton is None:
        return 0.0  # the bridge's nominal stem
    seg = plant.skeleton.segments[int(mission.start_segment)]
    return float(seg.frame_at(float(mission.start_s))[-1])

