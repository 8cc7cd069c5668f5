"""The kinematic STEMbot on the stem surface.

State: the segment it grips, the arc length ``s`` of its lower (drive) wheels along that
segment's axis, its ``angle`` around the axis (counter-clockwise seen from the distal end, from
the segment's frame normal) and its ``pitch`` (positive: the body top tilts away from the stem,
which lengthens the ToF range). Body frame: origin on the stem surface under the drive wheels,
x outward (the surface normal n), z along the stem towards its tip (the heading b), y = z x x.

Motions are the paper's three primitives, driven by normalised motor commands through a
first-order motor lag: vertical traversal, yaw around the stem and pitch. Each has slip noise.
The pitch is unstable on purpose: gravity tips the body back and the tilt grows unless the motors
correct it, so a PID on the ToF distance has something real to hold; past
``contact_lost_pitch`` the upper wheels leave the stem and traversal and yaw stop working.

Stalls (``stalled``, with ``stall_reason``): a protrusion higher than the torque allows under a
wheel, a branch in the way whose docking geometry is infeasible, the stem tip or its base. At a
junction with a feasible geometry the robot pivots onto the branch: through the inner corner
when the branch leaves on its side, over the rounded knee when the stem ends in a fork or an
elbow and it is on the outer side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .docking import docking_value, inner_corner, radial_direction
from .errors import RobotError
from common.robot_geometry import TOF_HEIGHT_M, TOF_STANDOFF_M, WHEEL_BASE_M, default_T_body_camera  # noqa: F401  (re-exported)
from common.se3 import make_T

from .frames import cross3, normalize, rot_y, rotation_between, slerp_rotation, unit3
from .plant import Plant
from .scene import Scene, make_scene
from .tof import ToFConfig, VL6180X


@dataclass
class RobotConfig:
    """Defaults follow the paper's robot: 700:1 gearmotors, a 60 mm body, d_ToF 16-21 mm."""

    vertical_speed: float = 0.015  # m/s at full command (700:1 gearmotor on ~20 mm wheels, loaded)
    yaw_speed: float = 0.010  # surface speed around the stem at full command (m/s)
    pitch_rate: float = 0.8  # rad/s at full command
    motor_tau: float = 0.03  # s, motor + gearbox response time
    slip_sigma: float = 0.05  # relative slip noise on each motion
    slip_rate: float = 0.15  # brief wheel-slip events per second of motion
    slip_duration: float = 0.08  # s, during which a motion makes 20 % of its progress
    angle_creep: float = 0.03  # rad of unwanted yaw per radius of vertical travel (sigma)
    pitch_drift: float = 0.03  # rad/s: gravity tips the body back
    pitch_instability: float = 0.3  # 1/s: the tilt grows by itself away from pitch_rest
    pitch_noise: float = 0.01  # rad/sqrt(s) random disturbance
    pitch_rest: float = 0.0
    pitch_min: float = -0.05  # the upper wheels press on the stem: cannot lean further in
    pitch_max: float = 0.7
    contact_lost_pitch: float = 0.45  # upper wheels leave the stem beyond this (about 26 deg)
    initial_pitch: float = 0.22  # about the pitch that gives a 20 mm ToF reading
    max_protrusion_m: float = 0.003  # torque limit expressed as the highest bump it can climb
    wheel_base: float = WHEEL_BASE_M  # drive wheels to pitch/yaw wheels along the stem (m)
    wheel_sector: float = 1.3  # rad: bumps within this angle of the body are under a wheel
    branch_sector: float = np.pi / 2  # rad: a branch leaving within this angle is in the way
    docking_epsilon: float = 0.40  # the paper's branch switching threshold
    transition_length: float = 0.03  # wheel travel to roll over a 90-degree outer knee (m)
    tof_height: float = TOF_HEIGHT_M  # ToF above the drive wheel contact, below the upper wheels (m)
    tof_standoff: float = TOF_STANDOFF_M  # ToF window to the stem surface at zero pitch (m)
    tip_margin: float = 0.01  # the robot stops this far before a stem tip (m)
    T_body_camera: np.ndarray = field(default_factory=default_T_body_camera)
    tof: ToFConfig = field(default_factory=ToFConfig)


@dataclass
class RobotState:
    segment: int = 0
    s: float = 0.04
    angle: float = 0.0
    pitch: float | None = None  # None: RobotConfig.initial_pitch


@dataclass
class _Transition:
    """Progress through a junction, ``u`` from 0 (on the parent) to 1 (on the child).

    Inner corner: the upper wheels already roll on the branch while the drive wheels climb the
    last wheel base of the parent up to the corner line; the body is the chord between both
    contacts. Outer knee: the drive wheels roll over the joint sphere at the junction."""

    parent: int
    child: int
    s_corner: float  # parent arc length of the corner line (inner) or the junction (outer)
    s_child: float  # child arc length where the robot ends up
    length: float  # drive-wheel travel through the transition
    outer: bool
    u: float
    angle: float  # junction angle (rad)

    @property
    def s_parent(self) -> float:
        """Where the transition starts on the parent."""
        return self.s_corner if self.outer else self.s_corner - self.length


class SimRobot:
    """Kinematic robot; see the module docstring. ``step`` implements the bridge protocol."""

    def __init__(self, plant: Plant, start: RobotState | tuple | None = None,
                 config: RobotConfig | None = None, seed: int = 0, scene: Scene | None = None):
        if plant.skeleton is None:
            raise RobotError(f"plant {plant.name!r} has no skeleton: the robot needs stem axes")
        self.plant = plant
        self.skel = plant.skeleton
        self.config = config or RobotConfig()
        self.rng = np.random.default_rng(seed)
        self.scene = scene if scene is not None else make_scene(plant, background=None)
        st = start if isinstance(start, RobotState) else RobotState(*start) if start else RobotState()
        if not 0 <= st.segment < len(self.skel):
            raise RobotError(f"start segment {st.segment} not in 0..{len(self.skel) - 1}")
        seg = self.skel[st.segment]
        if not 0 <= st.s <= seg.length:
            raise RobotError(f"start s={st.s} outside segment {st.segment} (0..{seg.length:.3f} m)")
        self.segment = st.segment
        self.s = float(st.s)
        self.angle = float(st.angle)
        self.pitch = float(self.config.initial_pitch if st.pitch is None else st.pitch)
        self.transition: _Transition | None = None
        self.time = 0.0
        self.stalled = False
        self.stall_reason = ""
        self.contact = True
        self.odometry = 0.0  # signed wheel travel actually made (m)
        self._motor = np.zeros(3)
        self._slip_until = -1.0
        self._bumps: dict[int, list] = {}
        for b in plant.protrusions:
            if b.height > self.config.max_protrusion_m:  # lower ones roll under the wheels
                self._bumps.setdefault(b.segment, []).append(b)
        self.tof = VL6180X(self.config.tof, seed=seed + 1)
        self._update_tof(force=True)

    # ------------------------------------------------------------------ protocol
    def step(self, dt: float, vertical: float, yaw: float, pitch: float) -> None:
        """Advance ``dt`` seconds under normalised motor commands in [-1, 1]."""
        cmd = np.array([vertical, yaw, pitch], float)
        if not (np.isfinite(dt) and dt >= 0 and np.all(np.isfinite(cmd))):
            raise RobotError("step needs a finite dt >= 0 and finite commands")
        if dt == 0:
            return
        c = self.config
        cmd = np.clip(cmd, -1.0, 1.0)
        self._motor += (1.0 - np.exp(-dt / c.motor_tau)) * (cmd - self._motor)
        v, w, p = self._motor
        self.time += dt
        moving = abs(v) > 1e-3 or abs(w) > 1e-3
        if moving and self._slip_until < self.time and self.rng.random() < c.slip_rate * dt:
            self._slip_until = self.time + c.slip_duration
        grip = 0.2 if self.time < self._slip_until else 1.0
        # Pitch: commanded rate, gravity drift, the unstable tilt, noise.
        dp = (p * c.pitch_rate + c.pitch_drift + c.pitch_instability * (self.pitch - c.pitch_rest)) * dt
        dp += self.rng.normal(0.0, c.pitch_noise * np.sqrt(dt))
        self.pitch = float(np.clip(self.pitch + dp, c.pitch_min, c.pitch_max))
        self.contact = self.pitch < c.contact_lost_pitch
        self.stalled, self.stall_reason = False, ""
        if self.contact:
            if abs(w) > 1e-6 and self.transition is None:
                _, _, _, r = self.skel[self.segment].radial(self.s, self.angle)
                slip = grip * max(0.0, 1.0 + self.rng.normal(0.0, c.slip_sigma))
                self.angle = float(self.angle + w * c.yaw_speed * dt * slip / r)
            if abs(v) > 1e-6:
                slip = grip * max(0.0, 1.0 + self.rng.normal(0.0, c.slip_sigma))
                ds = v * c.vertical_speed * dt * slip
                moved = self._advance(ds)
                self.odometry += moved
                if self.transition is None and moved != 0.0:
                    r = self.skel[self.segment].frame_at(self.s)[4]
                    self.angle += self.rng.normal(0.0, c.angle_creep * abs(moved) / r)
        self._update_tof()

    def tof_distance_m(self) -> float | None:
        return self.tof.value

    def body_pose(self) -> np.ndarray:
        R, p = self._surface_pose()
        return make_T(R @ rot_y(self.pitch), p)

    def camera_pose(self) -> np.ndarray:
        return self.body_pose() @ self.config.T_body_camera

    @property
    def state(self) -> dict:
        return {"segment": self.segment, "s": self.s, "angle": self.angle, "pitch": self.pitch,
                "transition": None if self.transition is None else
                {"parent": self.transition.parent, "child": self.transition.child, "u": self.transition.u},
                "stalled": self.stalled, "stall_reason": self.stall_reason, "contact": self.contact,
                "time": self.time, "odometry": self.odometry}

    # ------------------------------------------------------------------ geometry
    def _frame(self, seg_id: int, s: float, angle: float):
        seg = self.skel[seg_id]
        p, t, n, b, r = seg.frame_at(s)
        e = np.cos(angle) * n + np.sin(angle) * b
        R = np.empty((3, 3))
        R[:, 0], R[:, 1], R[:, 2] = e, cross3(t, e), t
        return R, p + r * e, p, r

    def _surface_pose(self):
        tr = self.transition
        if tr is None:
            # The body rests on both wheel pairs: on a curved stem it follows the chord from the
            # drive-wheel contact to the upper-wheel contact, not the local tangent.
            R, pos, _, _ = self._frame(self.segment, self.s, self.angle)
            seg = self.skel[self.segment]
            w = self.config.wheel_base
            if seg.length > self.s + 1e-6:
                up = min(self.s + w, seg.length)
                _, pos2, _, _ = self._frame(self.segment, up, self.angle)
                chord = pos2 + R[:, 2] * (w - (up - self.s)) - pos
                R = rotation_between(R[:, 2], unit3(chord)) @ R
            return R, pos
        if tr.outer:  # roll over the joint sphere centred on the junction
            Ra, pa, _, ra = self._frame(tr.parent, tr.s_corner, self.angle)
            Rb, pb, _, rb = self._frame(tr.child, tr.s_child, self.angle)
            J = self.skel[tr.child].points[0]
            na, nb = normalize(pa - J), normalize(pb - J)
            n = slerp_rotation(np.eye(3), rotation_between(na, nb), tr.u) @ na
            return slerp_rotation(Ra, Rb, tr.u), J + ((1 - tr.u) * ra + tr.u * rb) * n
        w = self.config.wheel_base
        a = w * (1.0 - tr.u)  # drive wheels below the corner line
        R, pos, _, _ = self._frame(tr.parent, tr.s_corner - a, self.angle)
        t = R[:, 2]
        d = self.skel[tr.child].T[0]
        ct, st = np.cos(tr.angle), np.sin(tr.angle)
        c = -a * ct + np.sqrt(max(w * w - (a * st) ** 2, 0.0))  # upper wheels along the branch
        heading = normalize(a * t + c * d)
        return rotation_between(t, heading) @ R, pos

    def surface_point(self) -> np.ndarray:
        """The drive-wheel contact point (body origin) in the world."""
        return self._surface_pose()[1]

    def tof_ray(self):
        T = self.body_pose()
        c = self.config
        origin = T[:3, :3] @ np.array([c.tof_standoff, 0.0, c.tof_height]) + T[:3, 3]
        return origin, -T[:3, 0]

    def _update_tof(self, force: bool = False) -> None:
        if force:
            self.tof._next_t = self.time
        if self.time + 1e-12 >= self.tof._next_t:
            o, d = self.tof_ray()
            self.tof.update(self.time, self.scene, o, d)

    # ------------------------------------------------------------------ motion along the stem
    def _stall(self, reason: str) -> None:
        self.stalled, self.stall_reason = True, reason

    def _advance(self, ds: float) -> float:
        """Move ``ds`` metres of wheel travel (signed); returns the travel actually made."""
        done = 0.0
        for _ in range(8):  # a step crosses at most a few events
            if abs(ds - done) < 1e-12:
                break
            rest = ds - done
            if self.transition is not None:
                done += self._advance_transition(rest)
            else:
                moved, event = self._advance_segment(rest)
                done += moved
                if event is None:
                    break
                if event == "stop":
                    break
        return done

    def _advance_transition(self, rest: float) -> float:
        tr = self.transition
        u = tr.u + rest / tr.length
        if 0.0 < u < 1.0:
            tr.u = u
            return rest
        if u >= 1.0:
            used = (1.0 - tr.u) * tr.length
            self.segment, self.s, self.transition = tr.child, tr.s_child, None
            return used
        used = -tr.u * tr.length
        self.segment, self.s, self.transition = tr.parent, tr.s_parent, None
        return used

    def _advance_segment(self, rest: float):
        """Move along the current segment up to the first event; returns (moved, event)."""
        c = self.config
        seg = self.skel[self.segment]
        s0, s1 = self.s, self.s + rest
        up = rest > 0
        events = []  # (distance from s0, kind, payload)
        # Protrusions under either wheel pair (drive wheels at s, pitch/yaw wheels a wheel base up).
        for b in self._bumps.get(seg.id, ()):
            if abs(np.angle(np.exp(1j * (b.angle - self.angle)))) > c.wheel_sector:
                continue
            lo, hi = b.s - 2.5 * b.width, b.s + 2.5 * b.width
            for o in (0.0, c.wheel_base):
                if up and s0 + o <= lo + 1e-9 and s1 + o > lo:
                    events.append((lo - o - s0, "stop", f"torque limit: protrusion of {b.height * 1000:.1f} mm"))
                if not up and s0 + o >= hi - 1e-9 and s1 + o < hi:
                    events.append((s0 - (hi - o), "stop", f"torque limit: protrusion of {b.height * 1000:.1f} mm"))
        # Junctions on this segment.
        n_world = self.skel[seg.id].radial(s0, self.angle)[0]
        kids = self.skel.junctions_on(seg.id)
        ends_here = [j for j in kids if j.parent_ends]
        for j in kids:
            if j.parent_ends:
                continue
            t, rp, rc = j.parent_tangent, j.parent_radius, j.child_radius
            u_c = radial_direction(t, j.direction)
            delta = np.arccos(np.clip(np.dot(n_world, u_c), -1, 1))
            if delta > c.branch_sector or j.angle < np.radians(8):
                continue  # leaves from the far side: the robot passes it
            x, _ = inner_corner(rp, rc, j.angle)
            if up:
                trig = j.s + x - c.wheel_base  # the upper wheels meet the branch
                if s0 - 1e-9 <= trig <= s1 + 1e-9:
                    events.append((trig - s0, "junction", j))
            else:
                # Coming down onto a branch that leaves upwards on this side: it is in the way.
                stop = j.s + rc / max(np.sin(j.angle), 0.2) + 0.002
                if s1 - 1e-9 <= stop <= s0 + 1e-9:
                    events.append((s0 - stop, "stop", "branch in the way (yaw around it first)"))
        if up:
            if ends_here:
                trig = seg.length
                # The inner corner comes earlier for the child on the robot's side.
                for j in ends_here:
                    _, t, _, _, rp = seg.frame_at(j.s)
                    if np.dot(n_world, radial_direction(t, j.direction)) > 0:
                        x = inner_corner(rp, self.skel[j.child].radii[0], j.angle)[0]
                        trig = min(trig, j.s + x - c.wheel_base)
                if trig <= s1 + 1e-9:
                    events.append((max(trig - s0, 0.0), "fork", ends_here))
            elif s1 >= seg.length - c.tip_margin:
                events.append((max(seg.length - c.tip_margin - s0, 0.0), "stop", "stem tip"))
        else:
            low = 0.0
            if seg.parent < 0:
                low = 0.02  # the pot / soil: the wheels stay above it
                if s1 <= low + 1e-9:
                    events.append((max(s0 - low, 0.0), "stop", "base of the stem"))
            else:
                entry = self._entry_s(seg.id)
                if s1 <= entry + 1e-9:
                    events.append((max(s0 - entry, 0.0), "back", None))
        if not events:
            self.s = float(s1)
            return rest, None
        dist, kind, payload = min(events, key=lambda e: e[0])
        self.s = float(s0 + dist if up else s0 - dist)
        moved = dist if up else -dist
        if kind == "stop":
            self._stall(payload)
            return moved, "stop"
        if kind == "junction":
            if not self._start_transition(payload):
                return moved, "stop"
            return moved, "junction"
        if kind == "fork":
            if not self._start_fork(payload):
                return moved, "stop"
            return moved, "junction"
        if kind == "back":
            if not self._start_back():
                return moved, "stop"
            return moved, "junction"
        return moved, None

    def _geometry(self, j, parent_s: float):
        seg = self.skel[j.parent]
        _, t, _, _, rp = seg.frame_at(j.s)
        rc = float(self.skel[j.child].radii[0])
        n = seg.radial(parent_s, self.angle)[0]
        inner = bool(np.dot(n, radial_direction(t, j.direction)) > 0)
        x, y = inner_corner(rp, rc, j.angle)
        return t, n, inner, x, y

    def _make_transition(self, j, inner: bool, x: float, y: float, u: float) -> _Transition:
        c = self.config
        if inner:
            return _Transition(j.parent, j.child, j.s + x, y, c.wheel_base, False, u, j.angle)
        length = max(0.005, c.transition_length * j.angle / (np.pi / 2))
        return _Transition(j.parent, j.child, j.s, 0.0, length, True, u, j.angle)

    def _start_transition(self, j) -> bool:
        t, n, inner, x, y = self._geometry(j, self.s)
        dv = docking_value(t, n, j.direction)
        if dv >= self.config.docking_epsilon:
            self._stall(f"docking: branch {j.child} leaves sideways (|m.b|={dv:.2f} >= "
                        f"{self.config.docking_epsilon:.2f}); yaw to face it or away from it")
            return False
        self.transition = self._make_transition(j, inner, x, y, 0.0)
        return True

    def _start_fork(self, ends) -> bool:
        best, best_score, values = None, -np.inf, []
        for j in ends:
            t, n, inner, x, y = self._geometry(j, self.s)
            dv = docking_value(t, n, j.direction)
            values.append(dv)
            if dv < self.config.docking_epsilon:
                score = float(np.dot(n, radial_direction(t, j.direction)))
                if score > best_score:
                    best, best_score = (j, inner, x, y), score
        if best is None:
            self._stall("docking: no branch of the fork is reachable from this side "
                        f"(|m.b| = {', '.join(f'{v:.2f}' for v in values)}); yaw first")
            return False
        j, inner, x, y = best
        tr = self._make_transition(j, inner, x, y, 0.0)
        if not inner:
            # The fork triggers at the inner corner of the other branch when that comes first:
            # an outer transition only starts at the junction itself.
            if self.s < tr.s_corner - 1e-9:
                self.s = tr.s_corner
        self.transition = tr
        return True

    def _parent_junction(self, seg_id: int):
        return self.skel.parent_junction(seg_id)

    def _entry_s(self, seg_id: int) -> float:
        """Arc length on a child below which the robot pivots back onto its parent."""
        j = self._parent_junction(seg_id)
        # The robot keeps its angle through a transition (frames are carried over), so the
        # side it would arrive on is the parent's normal at the same angle.
        _, _, inner, _, y = self._geometry(j, j.s)
        return y if inner else 0.0

    def _start_back(self) -> bool:
        j = self._parent_junction(self.segment)
        t, n, inner, x, y = self._geometry(j, j.s)
        dv = docking_value(t, n, j.direction)
        if dv >= self.config.docking_epsilon:
            self._stall(f"docking: cannot pivot back onto stem {j.parent} from this angle")
            return False
        self.transition = self._make_transition(j, inner, x, y, 1.0)
        return True
