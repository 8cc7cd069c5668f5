"""From bus payloads to Rerun entities: what the viewer draws for each key (pure; no Zenoh, no Rerun).

``Scene.handle(key, payload, t_ns)`` decodes one payload and returns the ``Entity`` records to
log at time ``t_ns``; ``sink.py`` turns each into the Rerun archetype its ``kind`` names. The
scene keeps what a single message does not carry: the map replica (``map/delta`` applied on
``map/snapshot``), the trajectories, the last intrinsics and class lists. A payload that does not
decode, or that cannot be drawn, is counted and reported once per key (a ``log/viewer`` entry
and a warning), and the scene carries on.

Entity tree (world z up, metres; the camera frames are OpenCV's):

- ``world/camera`` (Transform3D, ``slam/pose``), ``world/camera/image`` (Pinhole), its children
  ``rgb``, ``depth`` (``camera/rgbd``) and ``labels`` (``semantics/labels``, SegmentationImage);
- ``world/trajectory/slam``, ``.../keyframes`` (``slam/trajectory``), ``.../truth`` (``sim/truth``);
- ``world/camera/image/detections`` (Boxes2D on the image, ``semantics/detections``),
  ``world/pests`` (Points3D, one per fused pest, coloured by class, ``semantics/pests``);
- ``world/map`` (Boxes3D coloured by class), ``world/plan/path``, ``world/plan/n``,
  ``world/plan/b`` (``planner/plan``), ``world/goal``;
- ``log/planner``, ``log/actions``, ``log/slam``, ``log/robot``, ``log/viewer`` (TextLog);
- ``robot/tof/distance_mm``, ``robot/motors/*``, ``robot/pid/*``, ``robot/attitude/*``,
  ``slam/latency_ms``, ``slam/inliers``, ``planner/planning_ms``, ``planner/coverage`` (an
  inspection's coverage, from the planner's ``info``), ``detector/pests`` (Scalars).
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from cli.viewer.config import ViewerConfig
from cli.viewer.draw import Polyline, annotation, class_colour, class_colours, label_ids, plan_arrows, thin_voxels
from common.errors import DecodeError
from common.keys import TOPICS, topic_of
from common.map_replica import GAP, MapReplica
from common.messages import (NO_LABEL, Action, ActionStatus, Detections, EStop, Frame, Goal, Labels, MapDelta,
                             MapSnapshot, Pests, Plan, PlannerStatus, Pose, RobotState, ServiceInfo, TofReading,
                             Trajectory, decode_any)
from services.semantics.mapper.logodds import decide

log = logging.getLogger("stembot.view")

WORLD = "world"
CAMERA = "world/camera"
IMAGE = "world/camera/image"
RGB, DEPTH, LABELS = f"{IMAGE}/rgb", f"{IMAGE}/depth", f"{IMAGE}/labels"
TRAJ_SLAM, TRAJ_KEYFRAMES, TRAJ_TRUTH = "world/trajectory/slam", "world/trajectory/keyframes", "world/trajectory/truth"
MAP = "world/map"
PLAN_PATH, PLAN_N, PLAN_B = "world/plan/path", "world/plan/n", "world/plan/b"
GOAL = "world/goal"
DETECTIONS, PESTS = f"{IMAGE}/detections", "world/pests"
LOG_PLANNER, LOG_ACTIONS, LOG_SLAM, LOG_ROBOT, LOG_VIEWER = "log/planner", "log/actions", "log/slam", "log/robot", "log/viewer"

# the Rerun archetypes an entity may name (``sink.py`` builds exactly these)
KINDS = frozenset({"Transform3D", "Pinhole", "Image", "DepthImage", "SegmentationImage", "LineStrips3D", "Boxes3D",
                   "Boxes2D",
                   "Points3D", "Arrows3D", "TextLog", "Scalars", "AnnotationContext", "ViewCoordinates"})
COLOURS = {"slam": (31, 119, 180), "keyframes": (255, 127, 14), "truth": (127, 127, 127), "plan": (214, 39, 40),
           "n": (23, 190, 207), "b": (227, 119, 194), "goal": (255, 215, 0)}
_BAD_ACTION_STATES = ("failed", "rejected")
_BAD_PLANNER_STATES = ("unreachable", "stopped")


@dataclass
class Entity:
    """One thing to log: the Rerun archetype ``kind`` with its keyword ``fields`` at ``path``."""

    path: str
    kind: str
    fields: dict[str, Any]
    static: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"entity {self.path!r}: {self.kind!r} is not one of the viewer's kinds")


@dataclass
class KeyStats:
    """What became of the payloads of one topic."""

    messages: int = 0
    shown: int = 0
    skipped: int = 0      # throttled (images) or nothing new to draw
    decode_errors: int = 0
    display_errors: int = 0
    first_error: str = ""


def text(path: str, message: str, level: str = "INFO") -> Entity:
    return Entity(path, "TextLog", {"text": message, "level": level})


def scalar(path: str, value: float) -> Entity:
    return Entity(path, "Scalars", {"scalars": [float(value)]})


def transform(path: str, T: np.ndarray) -> Entity:
    return Entity(path, "Transform3D", {"translation": np.asarray(T[:3, 3], np.float64),
                                        "mat3x3": np.asarray(T[:3, :3], np.float64)})


@dataclass
class _Periodic:
    """A whole-state entity (map, trajectory) redrawn at most every ``period_ns`` of timeline time."""

    period_ns: int
    last_ns: int | None = None
    dirty: bool = False

    def due(self, t_ns: int) -> bool:
        return self.dirty and (self.last_ns is None or t_ns - self.last_ns >= self.period_ns)

    def done(self, t_ns: int) -> None:
        self.last_ns, self.dirty = t_ns, False


@dataclass
class Scene:
    """The viewer's state between messages, and the entities each message becomes."""

    config: ViewerConfig = field(default_factory=ViewerConfig)

    def __post_init__(self) -> None:
        c = self.config
        self.stats: dict[str, KeyStats] = {}
        self.replica = MapReplica()
        # True once the replica holds the mapper's map exactly (a full delta or a snapshot, no gap
        # since); until then the live driver asks for ``map/snapshot``
        self.map_exact = False
        self._recent: deque[MapDelta] = deque(maxlen=64)  # replayed on top of a snapshot
        self.tracks = {name: Polyline(c.trajectory_min_step_m, c.trajectory_max_points) for name in ("slam", "truth")}
        self._keyframes = np.zeros((0, 3))
        self._periodic = {name: _Periodic(int(c.trajectory_period_s * 1e9)) for name in ("slam", "truth", "keyframes")}
        self._periodic["map"] = _Periodic(int(c.map_period_s * 1e9))
        self._last_image_ns: dict[str, int] = {}
        self._intrinsics: tuple | None = None
        self._label_classes: list[str] | None = None
        self._map_classes: list[str] | None = None
        self._slam_state = "ok"
        self._robot_flags: tuple | None = None
        self._planner_state: tuple | None = None
        self._handlers: dict[str, Callable[[Any, int], list[Entity]]] = {
            "camera/rgbd": self._frame, "slam/pose": self._pose, "slam/trajectory": self._trajectory,
            "sim/truth": self._truth, "semantics/labels": self._labels, "map/delta": self._delta,
            "map/snapshot": self._snapshot, "planner/plan": self._plan, "planner/goal": self._goal,
            "planner/status": self._planner_status, "cmd/action": self._action, "cmd/status": self._action_status,
            "cmd/estop": self._estop, "robot/tof": self._tof, "robot/state": self._robot_state,
            "semantics/detections": self._detections, "semantics/pests": self._pests, "info": self._info,
        }
        self._coverage: float | None = None

    # -- the entry points ---------------------------------------------------------------------------
    def start(self) -> list[Entity]:
        """What is logged once, before any message: the world's axes (z up)."""
        return [Entity(WORLD, "ViewCoordinates", {"name": "RIGHT_HAND_Z_UP"}, static=True)]

    def handle(self, key: str, payload: bytes, t_ns: int) -> list[Entity]:
        """The entities one payload on ``key`` becomes at time ``t_ns``; never raises for bad data."""
        topic = topic_of(key) or key
        st = self.stats.setdefault(topic, KeyStats())
        st.messages += 1
        handler = self._handlers.get(topic)
        if handler is None:  # info/*, unknown keys: nothing to draw
            st.skipped += 1
            return []
        try:
            msg = decode_any(payload)
            want = TOPICS[topic].schema
            if msg.SCHEMA != want:
                raise DecodeError(f"{topic}: a {msg.SCHEMA} where {want} is expected")
        except DecodeError as exc:
            st.decode_errors += 1
            return self._report(key, st, f"cannot decode {key}: {exc}")
        try:
            out = handler(msg, t_ns)
        except Exception as exc:  # a viewer outlives any one message it cannot draw; counted, shown once
            st.display_errors += 1
            return self._report(key, st, f"cannot draw {key}: {type(exc).__name__}: {exc}")
        if out:
            st.shown += 1
        else:
            st.skipped += 1
        return out

    def tick(self, t_ns: int) -> list[Entity]:
        """Whole-state entities (map, trajectories) whose redraw is due at ``t_ns``."""
        out: list[Entity] = []
        for name, p in self._periodic.items():
            if p.due(t_ns):
                out += self._draw(name)
                p.done(t_ns)
        return out

    def flush(self, t_ns: int) -> list[Entity]:
        """Every whole-state entity not yet drawn in its newest state (at the end of a run)."""
        out: list[Entity] = []
        for name, p in self._periodic.items():
            if p.dirty:
                out += self._draw(name)
                p.done(t_ns)
        return out

    def errors(self) -> int:
        return sum(s.decode_errors + s.display_errors for s in self.stats.values())

    def _report(self, key: str, st: KeyStats, message: str) -> list[Entity]:
        if st.decode_errors + st.display_errors > 1:
            return []  # once per key: a broken publisher would flood the log otherwise
        st.first_error = message
        log.warning("%s (further errors on this key are counted, not shown)", message)
        return [text(LOG_VIEWER, message, "WARN")]

    def _mark(self, name: str, t_ns: int) -> list[Entity]:
        self._periodic[name].dirty = True
        return self.tick(t_ns)

    def _draw(self, name: str) -> list[Entity]:
        r = self.config.line_radius_m
        if name in ("slam", "truth"):
            pts = self.tracks[name].points()
            return [Entity(TRAJ_SLAM if name == "slam" else TRAJ_TRUTH, "LineStrips3D",
                           {"strips": [pts] if len(pts) > 1 else [], "colors": [COLOURS[name]], "radii": [r]})]
        if name == "keyframes":
            return [Entity(TRAJ_KEYFRAMES, "LineStrips3D", {"strips": [self._keyframes] if len(self._keyframes) > 1 else [],
                                                            "colors": [COLOURS["keyframes"]], "radii": [r]})]
        return self._draw_map()

    # -- camera -----------------------------------------------------------------------------------
    def _image_due(self, path: str, t_ns: int) -> bool:
        period = self.config.image_period_ns
        last = self._last_image_ns.get(path)
        if period and last is not None and t_ns - last < period:
            return False
        self._last_image_ns[path] = t_ns
        return True

    def _frame(self, f: Frame, t_ns: int) -> list[Entity]:
        if not self._image_due(DEPTH, t_ns):
            return []
        k = f.intrinsics
        out = []
        intr = (k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        if intr != self._intrinsics:
            self._intrinsics = intr
            out.append(Entity(IMAGE, "Pinhole", {"image_from_camera": k.matrix(), "resolution": [k.width, k.height]}))
        if f.rgb is not None:
            out.append(Entity(RGB, "Image", {"image": f.rgb}))
        out.append(Entity(DEPTH, "DepthImage", {"image": f.depth, "meter": float(f.depth_scale)}))
        return out

    def _labels(self, lab: Labels, t_ns: int) -> list[Entity]:
        if not self._image_due(LABELS, t_ns):
            return []
        out = []
        if lab.classes != self._label_classes:
            self._label_classes = list(lab.classes)
            out.append(Entity(LABELS, "AnnotationContext", {"classes": annotation(lab.classes)}, static=True))
        out.append(Entity(LABELS, "SegmentationImage", {"image": label_ids(lab.index, NO_LABEL)}))
        return out

    # -- poses --------------------------------------------------------------------------------------
    def _pose(self, p: Pose, t_ns: int) -> list[Entity]:
        out = [transform(CAMERA, p.T_world_camera), scalar("slam/latency_ms", p.latency_ms),
               scalar("slam/inliers", p.inliers)]
        if p.state != self._slam_state:
            out.append(text(LOG_SLAM, f"tracking {p.state} at frame {p.seq}", "WARN" if p.state == "lost" else "INFO"))
            self._slam_state = p.state
        if p.state != "lost" and self.tracks["slam"].add(p.T_world_camera[:3, 3]):
            out += self._mark("slam", t_ns)
        return out

    def _truth(self, p: Pose, t_ns: int) -> list[Entity]:
        return self._mark("truth", t_ns) if self.tracks["truth"].add(p.T_world_camera[:3, 3]) else []

    def _trajectory(self, tr: Trajectory, t_ns: int) -> list[Entity]:
        self._keyframes = np.asarray(tr.poses[:, :3, 3], np.float64).reshape(-1, 3)
        return [text(LOG_SLAM, f"{tr.reason}: {len(tr.seqs)} keyframes corrected (epoch {tr.epoch})")] \
            + self._mark("keyframes", t_ns)

    # -- the map ------------------------------------------------------------------------------------
    def _delta(self, d: MapDelta, t_ns: int) -> list[Entity]:
        self._recent.append(d)
        result = self.replica.apply_delta(d)
        if result == GAP:
            # Missed deltas (a late start, a recording that began mid-run): ask for a snapshot,
            # and meanwhile draw what we have with this delta's voxels on top, so the map grows
            # from what was received instead of staying blank until a snapshot comes.
            self.map_exact = False
            self._merge_over_gap(d)
        elif d.full:
            self.map_exact = True
        return self._mark("map", t_ns)

    def _merge_over_gap(self, d: MapDelta) -> None:
        r = self.replica
        same = r.ready and r.epoch == d.epoch and r.classes == list(d.classes) and r.resolution == d.resolution
        keys, lo = r.voxels() if same else (np.zeros((0, 3), np.int32), np.zeros((0, len(d.classes)), np.float32))
        base = MapSnapshot(epoch=d.epoch, seq=d.seq - 1, stamp_ns=d.stamp_ns, resolution=d.resolution,
                           classes=list(d.classes), keys=keys.copy(), logodds=lo.copy())
        r.apply_snapshot(base)  # replays the kept deltas, this one among them, on top
        if r.seq < d.seq:
            r.apply_delta(d)

    def _snapshot(self, snap: MapSnapshot, t_ns: int) -> list[Entity]:
        r = self.replica
        if self.map_exact and snap.epoch == r.epoch and snap.seq <= r.seq:
            return []  # the deltas already gave us this map or a newer one
        # Take it even over a replica patched across a gap, then replay the deltas received
        # since the snapshot was taken (its reply can be overtaken by the live stream).
        r.needs_resync = True
        r.apply_snapshot(snap)
        results = [r.apply_delta(d) for d in sorted(self._recent, key=lambda d: d.seq)
                   if d.epoch == snap.epoch and d.seq > snap.seq]
        self.map_exact = GAP not in results
        return self._mark("map", t_ns)

    def map_voxels(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Centres, class numbers (1..K) and cell size of the occupied voxels to draw, thinned."""
        keys, lo = self.replica.voxels()
        if len(keys) == 0:
            return np.zeros((0, 3)), np.zeros(0, np.int8), float(self.replica.resolution)
        cls = decide(lo)
        occ = cls > 0
        return thin_voxels(keys[occ], cls[occ], self.replica.resolution, self.config.max_voxels)

    def _draw_map(self) -> list[Entity]:
        out = []
        classes = self.replica.classes
        if classes and classes != self._map_classes:
            self._map_classes = list(classes)
            out.append(Entity(MAP, "AnnotationContext", {"classes": annotation(classes, "free")}, static=True))
        centres, cls, size = self.map_voxels()
        colours = class_colours(classes)[cls.astype(int) - 1] if len(cls) else np.zeros((0, 3), np.uint8)
        out.append(Entity(MAP, "Boxes3D", {"centers": centres, "half_sizes": [[size / 2] * 3],
                                           "colors": colours, "class_ids": cls.astype(np.uint16),
                                           "fill_mode": "solid"}))
        return out

    # -- planner and commands ---------------------------------------------------------------------
    def _plan(self, p: Plan, t_ns: int) -> list[Entity]:
        c = self.config
        origins, n, b = plan_arrows(p.path, p.normals, p.headings, c.arrow_length_m, c.max_arrows)
        steps = Counter(p.primitives)
        summary = ", ".join(f"{k} x{v}" for k, v in sorted(steps.items())) or "no steps"
        return [
            Entity(PLAN_PATH, "LineStrips3D", {"strips": [p.path] if len(p.path) > 1 else [],
                                               "colors": [COLOURS["plan"]], "radii": [c.line_radius_m]}),
            Entity(PLAN_N, "Arrows3D", {"origins": origins, "vectors": n, "colors": [COLOURS["n"]]}),
            Entity(PLAN_B, "Arrows3D", {"origins": origins, "vectors": b, "colors": [COLOURS["b"]]}),
            scalar("planner/planning_ms", p.planning_ms),
            text(LOG_PLANNER, f"plan for {p.goal_id}: {len(p.path)} states ({summary}), {p.expansions} expansions, "
                              f"{p.planning_ms:.0f} ms, map {p.map_epoch}.{p.map_seq}", "DEBUG"),
        ]

    def _goal(self, g: Goal, t_ns: int) -> list[Entity]:
        if g.kind == "cancel":
            return [text(LOG_PLANNER, f"goal {g.id} cancelled"),
                    Entity(GOAL, "Points3D", {"positions": np.zeros((0, 3))})]
        where = ", ".join(f"{v:+.3f}" for v in g.point)
        return [Entity(GOAL, "Points3D", {"positions": g.point.reshape(1, 3), "colors": [COLOURS["goal"]],
                                          "radii": [4 * self.config.line_radius_m], "labels": [g.id]}),
                text(LOG_PLANNER, f"{g.kind} goal {g.id} at ({where}) m")]

    def _planner_status(self, s: PlannerStatus, t_ns: int) -> list[Entity]:
        now = (s.state, s.cause, s.reason, s.goal_id)
        if now == self._planner_state:
            return []  # the planner repeats its status; the log shows changes
        self._planner_state = now
        cause = "" if s.cause == "none" else f" [{s.cause}]"
        return [text(LOG_PLANNER, f"{s.state}{cause}: {s.reason} (goal {s.goal_id or '-'}, step {s.step})",
                     "WARN" if s.state in _BAD_PLANNER_STATES else "INFO")]

    def _action(self, a: Action, t_ns: int) -> list[Entity]:
        unit = "mm" if a.primitive in ("UP", "DOWN") else "deg"
        size = a.magnitude * 1e3 if unit == "mm" else np.degrees(a.magnitude)
        return [text(LOG_ACTIONS, f"{a.primitive} {size:.1f} {unit} in {a.duration_s:.2f} s ({a.id}, {a.source or '?'})")]

    def _action_status(self, s: ActionStatus, t_ns: int) -> list[Entity]:
        return [text(LOG_ACTIONS, f"{s.id}: {s.state}" + (f" ({s.reason})" if s.reason else ""),
                     "WARN" if s.state in _BAD_ACTION_STATES else "DEBUG")]

    def _estop(self, e: EStop, t_ns: int) -> list[Entity]:
        what = "engaged" if e.engaged else "released"
        return [text(LOG_ACTIONS, f"e-stop {what} by {e.source or '?'}: {e.reason}", "WARN" if e.engaged else "INFO")]

    # -- pests and coverage (inspection) -------------------------------------------------------------
    def _detections(self, d: Detections, t_ns: int) -> list[Entity]:
        """The detector's boxes over the camera image (its classes' colours, the confidence)."""
        boxes = np.array([det.box for det in d.detections], float).reshape(-1, 4)
        return [Entity(DETECTIONS, "Boxes2D", {
            "mins": boxes[:, :2], "sizes": boxes[:, 2:] - boxes[:, :2],
            "colors": [class_colour(det.label) for det in d.detections],
            "labels": [f"{det.label} {det.confidence:.2f}" for det in d.detections]})]

    def _pests(self, p: Pests, t_ns: int) -> list[Entity]:
        """The fused pests in the world: a point per pest, its radius its position's sigma."""
        pos = np.array([e.position for e in p.pests], float).reshape(-1, 3)
        return [Entity(PESTS, "Points3D", {
            "positions": pos, "colors": [class_colour(e.label) for e in p.pests],
            "radii": [max(float(e.sigma_m), 4 * self.config.line_radius_m) for e in p.pests],
            "labels": [f"{e.id} {e.label} {e.confidence:.2f} ({e.views} views)" for e in p.pests]}),
                scalar("detector/pests", len(p.pests))]

    def _info(self, info: ServiceInfo, t_ns: int) -> list[Entity]:
        """An inspection's coverage, which the planner publishes in its ``info`` stats."""
        cov = info.stats.get("coverage") if info.name == "planner" else None
        if not isinstance(cov, (int, float)):
            return []
        out = [scalar("planner/coverage", float(cov))]
        if self._coverage is None or abs(float(cov) - self._coverage) >= 0.01:
            self._coverage = float(cov)
            out.append(text(LOG_PLANNER, f"inspection coverage {100 * float(cov):.0f} %"))
        return out

    # -- robot telemetry ----------------------------------------------------------------------------
    def _tof(self, r: TofReading, t_ns: int) -> list[Entity]:
        return [scalar("robot/tof/distance_mm", r.distance_m * 1e3)] if r.valid else []

    def _robot_state(self, s: RobotState, t_ns: int) -> list[Entity]:
        out = [scalar(f"robot/motors/{i}", m) for i, m in enumerate(s.motors)]
        out += [scalar("robot/pid/error_mm", s.pid_error_m * 1e3), scalar("robot/pid/output", s.pid_output),
                scalar("robot/attitude/pitch_deg", np.degrees(s.pitch)), scalar("robot/attitude/yaw_deg", np.degrees(s.yaw))]
        flags = (s.connected, s.estop, s.fault)
        if flags != self._robot_flags:
            self._robot_flags = flags
            bad = (not s.connected) or s.estop or bool(s.fault)
            out.append(text(LOG_ROBOT, f"link {'up' if s.connected else 'DOWN'}, e-stop {'ENGAGED' if s.estop else 'off'}"
                                       + (f", fault {s.fault}" if s.fault else "") + (f", firmware {s.firmware}" if s.firmware else ""),
                            "WARN" if bad else "INFO"))
        return out

