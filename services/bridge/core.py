"""The bridge core: actions in, timed motions to the Nano, status and telemetry out.

No Zenoh here: ``node.py`` feeds ``submit`` / ``estop`` and gives ``BridgeOutputs`` callbacks that
publish. The core owns the ``SerialLink`` and three threads: the link reader (telemetry, acks,
events), the keeper (handshake after every connect, heartbeats every ``heartbeat_s``), and the
executor (one action at a time, then the settle interval).

Safety and exactly-once rules (``docs/serial-protocol.md`` has the sequence diagrams):

- Every accepted action gets one wire id. A command without an ack is re-sent with the same id;
  the Nano acks a repeat as DUPLICATE and does not run it again.
- After a reconnect the core asks the Nano (``QueryAction``) what became of the action in flight.
  UNKNOWN means it never arrived, so it is sent now; RUNNING / DONE / FAILED are reported as they
  are. If the Nano's boot id changed it forgot everything, so an action that may have moved is
  reported failed and never re-sent. Queued actions wait for the link and are not lost.
- The Nano stops its motors 250 ms after the last host packet, at the end of every timed action,
  on STOP and on e-stop. The host e-stop latch survives reconnects and Nano resets.
"""

from __future__ import annotations

import collections
import logging
import random
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

from common.counters import Counters
from common.messages import Action, ActionStatus, RobotState, TofReading
from services.bridge import protocol as P
from services.bridge.config import BridgeConfig
from services.bridge.link import LinkDown, SerialLink
from services.bridge.motion import Motion, MotionRejected, plan_motion, unmix

log = logging.getLogger("bridge.core")

FAIL_REASONS = {
    P.FailReason.STOPPED: "stopped",
    P.FailReason.ESTOP: "e-stop",
    P.FailReason.WATCHDOG: "watchdog: the Nano heard no host for 250 ms (link lost); motors stopped",
    P.FailReason.TOF_LOST: "ToF reading lost",
    P.FailReason.STALL: "motor stall (torque limit)",
}
FAULTS = {
    P.FaultCode.WATCHDOG: "watchdog", P.FaultCode.TOF_INVALID: "tof invalid", P.FaultCode.ESTOP: "e-stop",
    P.FaultCode.STALL: "stall", P.FaultCode.BOOT: "boot",
    P.FaultCode.TOF_IMPLAUSIBLE: "tof implausible (something nearer than the stem in the beam; pitch held)",
}


def _noop(_msg: object) -> None:
    return None


@dataclass
class BridgeOutputs:
    """Where the core's messages go. Callbacks run in core threads and must not block for long."""

    status: Callable[[ActionStatus], None] = _noop
    tof: Callable[[TofReading], None] = _noop
    state: Callable[[RobotState], None] = _noop


@dataclass
class _Item:
    action: Action
    wire_id: int
    motion: Motion
    sent: bool = False
    boot_id: int = 0
    running_published: bool = False


class CoreStats(Counters):
    """Actions by outcome, resends, link recoveries, and the Nano's faults by name.

    ``watchdog_resets`` counts boots the Nano's hardware watchdog caused (HelloReply flags bit 1)."""

    NAMES = ("accepted", "rejected", "done", "failed", "resent", "ack_timeouts", "reconnects",
             "watchdog_resets")

    def __init__(self, **start: int) -> None:
        super().__init__(**start)
        self.faults: dict[str, int] = {}

    def as_dict(self) -> dict[str, Any]:
        return {**super().as_dict(), "faults": dict(self.faults)}


class BridgeCore:
    def __init__(self, cfg: BridgeConfig, outputs: BridgeOutputs | None = None, *,
                 session_id: int | None = None, clock_ns: Callable[[], int] = time.time_ns):
        self.cfg = cfg
        self.out = outputs or BridgeOutputs()
        self.clock_ns = clock_ns
        self.session_id = session_id if session_id is not None else (random.getrandbits(32) or 1)
        self.link = SerialLink(cfg.serial.port, cfg.serial.baud, on_packet=self._on_packet,
                               on_connect=self._on_connect, on_disconnect=self._on_disconnect,
                               reconnect_initial_s=cfg.serial.reconnect_initial_s,
                               reconnect_max_s=cfg.serial.reconnect_max_s)
        self.stats = CoreStats()
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        # link state (guarded by _cv)
        self._ready = False
        self._epoch = 0
        self._need_hello = False
        self._hello: Optional[P.HelloReply] = None
        self._boot_id = 0
        self._acks: dict[tuple[int, int], P.Ack] = {}
        self._events: dict[int, tuple[int, int, int]] = {}  # wire id -> (state, reason, counter)
        self._event_counter = 0
        # actions
        self._queue: collections.deque[_Item] = collections.deque()
        self._current: Optional[_Item] = None
        self._yaw_rate = cfg.actions.yaw_rate_rad_s  # of the latest turn: robot/state's yaw_rate_rad_s
        self._next_wire_id = 1
        self._accepted_ids: collections.OrderedDict[str, int] = collections.OrderedDict()
        self._settle_until = 0.0
        self._estop = False
        self._estop_reason = ""
        # telemetry
        self.last_tof: Optional[TofReading] = None
        self.last_state: Optional[P.State] = None
        self._fault = ""
        self._fault_t = 0.0
        self._last_state_pub = 0.0

    # ----------------------------------------------------------------------------- lifecycle
    def start(self) -> "BridgeCore":
        self.link.start()
        for fn, name in ((self._keeper, "bridge-keeper"), (self._executor, "bridge-executor")):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop the robot (a STOP if the link is up), fail what is left, close the port."""
        if self._stop.is_set():
            return
        with self._cv:
            self._stop.set()
            left = list(self._queue)
            self._queue.clear()
            self._cv.notify_all()
        for item in left:
            self._status(item.action.id, "failed", "bridge stopped")
        try:
            if self.link.connected:
                self.link.send(P.Stop())
        except LinkDown:
            pass
        for t in self._threads:
            t.join(2.0)
        self.link.close()

    def __enter__(self) -> "BridgeCore":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def ready(self) -> bool:
        return self._is_ready()

    def _is_ready(self) -> bool:
        # The link drops its port before its disconnect callback runs: check both.
        return self._ready and self.link.connected

    @property
    def estopped(self) -> bool:
        return self._estop

    def wait_ready(self, timeout: float) -> bool:
        with self._cv:
            return self._cv.wait_for(self._is_ready, timeout)

    def idle(self) -> bool:
        """No action running or queued."""
        with self._cv:
            return self._current is None and not self._queue

    # ----------------------------------------------------------------------------- commands in
    def submit(self, action: Action) -> None:
        """Take one ``cmd/action``: publishes accepted or rejected (with the reason) at once."""
        if action.primitive == "STOP":
            self._do_stop(action)
            return
        now_ns = self.clock_ns()
        with self._cv:
            reason = ""
            if action.id in self._accepted_ids:
                reason = "duplicate id: this action was already accepted"
            elif self._estop:
                reason = f"e-stop engaged ({self._estop_reason})" if self._estop_reason else "e-stop engaged"
            elif action.deadline_ns and action.deadline_ns <= now_ns:
                reason = "deadline already passed"
            elif len(self._queue) >= self.cfg.actions.queue_size:
                reason = f"queue full ({self.cfg.actions.queue_size} waiting)"
            motion = None
            if not reason:
                try:
                    motion = plan_motion(action.primitive, action.magnitude, action.duration_s, self.cfg.actions,
                                         action.radius_m)
                except MotionRejected as exc:
                    reason = str(exc)
            if reason:
                self.stats.rejected += 1
            else:
                assert motion is not None
                item = _Item(action, self._next_wire_id, motion)
                self._next_wire_id = (self._next_wire_id % 0xFFFFFFFF) + 1
                self._remember(action.id, item.wire_id)
                self._queue.append(item)
                self.stats.accepted += 1
                self._cv.notify_all()
        if reason:
            self._status(action.id, "rejected", reason)
        else:
            self._status(action.id, "accepted", "")

    def estop(self, engaged: bool, reason: str = "") -> None:
        """``cmd/estop``. Engaging stops the motors at once and fails the queue; it stays latched
        (also across reconnects and Nano resets) until released."""
        with self._cv:
            self._estop = engaged
            self._estop_reason = reason if engaged else ""
            left = list(self._queue) if engaged else []
            if engaged:
                self._queue.clear()
            self._cv.notify_all()
        ack = self._command(P.EStop(1 if engaged else 0))
        if ack is None:
            log.warning("e-stop %s not acknowledged (link down?); re-sent at reconnect",
                        "engage" if engaged else "release")
        for item in left:
            self.stats.failed += 1
            self._status(item.action.id, "failed", "e-stop")

    def halt(self, reason: str) -> int:
        """Stop the motors now and fail the queued actions, from the bridge's own side (its
        commander went away). Unlike an e-stop nothing latches: the next action runs. Returns
        how many actions were cut short (queued, plus the running one)."""
        with self._cv:
            left = list(self._queue)
            self._queue.clear()
            running = self._current is not None
        for item in left:
            self.stats.failed += 1
            self._status(item.action.id, "failed", reason)
        if running or left:
            log.warning("halt: %s (%d queued action(s) dropped)", reason, len(left))
        self._command(P.Stop())  # the running action fails with "stopped" via its event
        return len(left) + int(running)

    def _do_stop(self, action: Action) -> None:
        with self._cv:
            dup = action.id in self._accepted_ids
            if not dup:
                self._remember(action.id, 0)
            left = list(self._queue)
            self._queue.clear()
        if dup:
            self._status(action.id, "rejected", "duplicate id: this action was already accepted")
            return
        self._status(action.id, "accepted", "")
        for item in left:
            self.stats.failed += 1
            self._status(item.action.id, "failed", f"stopped by {action.id}")
        self._command(P.Stop())  # the running action fails with "stopped" via its event
        self._status(action.id, "done", "")

    def _remember(self, action_id: str, wire_id: int) -> None:
        self._accepted_ids[action_id] = wire_id
        while len(self._accepted_ids) > 100_000:
            self._accepted_ids.popitem(last=False)

    # ----------------------------------------------------------------------------- link callbacks
    def _on_connect(self) -> None:
        with self._cv:
            self._need_hello = True
            self._cv.notify_all()

    def _on_disconnect(self, reason: str) -> None:
        with self._cv:
            self._ready = False
            self._need_hello = False
            self._acks.clear()
            self._cv.notify_all()
        self._publish_state(force=True)

    def _on_packet(self, pkt: P.Packet) -> None:
        m = pkt.msg
        if isinstance(m, P.Tof):
            valid = m.distance != P.TOF_INVALID
            reading = TofReading(stamp_ns=self.clock_ns(), distance_m=(m.distance / P.TOF_UNITS_PER_M) if valid else 0.0,
                                 valid=valid, nano_ms=m.t_ms)
            self.last_tof = reading
            self.out.tof(reading)
        elif isinstance(m, P.State):
            self.last_state = m
            self._publish_state(from_nano=True)
        elif isinstance(m, P.Ack):
            with self._cv:
                self._acks[(m.ref_type, m.ref_seq)] = m
                if len(self._acks) > 64:
                    self._acks.pop(next(iter(self._acks)))
                self._cv.notify_all()
        elif isinstance(m, P.ActionEvent):
            with self._cv:
                self._event_counter += 1
                self._events[m.id] = (m.state, m.reason, self._event_counter)
                if len(self._events) > 256:
                    self._events.pop(next(iter(self._events)))
                self._cv.notify_all()
        elif isinstance(m, P.HelloReply):
            with self._cv:
                self._hello = m
                self._cv.notify_all()
        elif isinstance(m, P.Fault):
            name = FAULTS.get(m.code, f"fault {m.code}")
            self.stats.faults[name] = self.stats.faults.get(name, 0) + 1
            if m.code == P.FaultCode.BOOT:
                log.info("Nano fault: %s (detail %d)", name, m.detail)
            else:
                self._fault, self._fault_t = name, time.monotonic()
                log.warning("Nano fault: %s (detail %d)", name, m.detail)

    # ----------------------------------------------------------------------------- link helpers
    def _command(self, msg: P.Message, retries: Optional[int] = None) -> Optional[P.Ack]:
        """Send ``msg`` until the Nano acks it (``ack_retries`` re-sends). None when it never did."""
        tries = 1 + (self.cfg.serial.ack_retries if retries is None else retries)
        for attempt in range(tries):
            try:
                seq = self.link.send(msg)
            except LinkDown:
                return None
            deadline = time.monotonic() + self.cfg.serial.ack_timeout_s
            with self._cv:
                key = (msg.TYPE, seq)
                while key not in self._acks and not self._stop.is_set():
                    left = deadline - time.monotonic()
                    if left <= 0 or not self.link.connected:
                        break
                    self._cv.wait(left)
                ack = self._acks.pop(key, None)
            if ack is not None:
                return ack
            self.stats.ack_timeouts += 1
            if attempt + 1 < tries and isinstance(msg, P.ActionCmd):
                self.stats.resent += 1
        return None

    def _query(self, wire_id: int) -> Optional[tuple[int, int]]:
        """Ask the Nano for the state of one action; (state, reason) or None without an answer."""
        for _ in range(1 + self.cfg.serial.ack_retries):
            with self._cv:
                before = self._event_counter
            try:
                self.link.send(P.QueryAction(wire_id))
            except LinkDown:
                return None
            deadline = time.monotonic() + self.cfg.serial.ack_timeout_s
            with self._cv:
                while not self._stop.is_set():
                    ev = self._events.get(wire_id)
                    if ev is not None and ev[2] > before:
                        return ev[0], ev[1]
                    left = deadline - time.monotonic()
                    if left <= 0 or not self.link.connected:
                        break
                    self._cv.wait(left)
        return None

    def _handshake(self) -> bool:
        """Hello (same session id for the life of this process), PID parameters, e-stop state."""
        with self._cv:
            self._hello = None
        deadline = time.monotonic() + 5 * self.cfg.serial.hello_timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            try:
                self.link.send(P.Hello(P.PROTOCOL_VERSION, self.session_id))
            except LinkDown:
                return False
            with self._cv:
                self._cv.wait_for(lambda: self._hello is not None or not self.link.connected,
                                  self.cfg.serial.hello_timeout_s)
                hello = self._hello
            if not self.link.connected:
                return False
            if hello is not None:
                break
        else:
            return False
        if hello is None:
            return False
        if hello.protocol != P.PROTOCOL_VERSION:
            log.error("Nano speaks protocol %d, this bridge %d", hello.protocol, P.PROTOCOL_VERSION)
            return False
        pid = self.cfg.pid
        ack = self._command(P.SetParams(pid.kp, pid.ki, pid.kd, pid.setpoint_m * 1000.0, 1 if pid.enabled else 0))
        if ack is None or ack.code != P.AckCode.OK:
            log.error("Nano refused the PID parameters (%s)", ack)
            return False
        with self._cv:
            if hello.flags & P.HELLO_ESTOP_LATCHED and not self._estop:
                # The Nano still holds an e-stop from before this process: keep it, say so.
                self._estop, self._estop_reason = True, "latched in the Nano"
            engaged = self._estop
        if engaged and self._command(P.EStop(1)) is None:
            return False
        with self._cv:
            if self._boot_id and hello.boot_id != self._boot_id:
                log.warning("Nano reset (boot id %08x -> %08x)", self._boot_id, hello.boot_id)
            if hello.flags & P.HELLO_WATCHDOG_RESET and hello.boot_id != self._boot_id:
                # its firmware hung and the AVR watchdog reset it: it booted with the motors off
                self.stats.watchdog_resets += 1
                self._fault, self._fault_t = "hardware watchdog reset", time.monotonic()
                log.warning("the Nano's hardware watchdog reset it (its firmware hung); it booted with the motors off")
            self._boot_id = hello.boot_id
            self._ready = True
            self._need_hello = False
            self._epoch += 1
            if self._epoch > 1:
                self.stats.reconnects += 1
            self._cv.notify_all()
        log.info("Nano ready: firmware %d.%d boot %08x", hello.fw_major, hello.fw_minor, hello.boot_id)
        return True

    # ----------------------------------------------------------------------------- threads
    def _keeper(self) -> None:
        period = self.cfg.serial.heartbeat_s
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._cv:
                need_hello = self._need_hello and self.link.connected
                ready = self._ready
            if need_hello:
                if not self._handshake():
                    self._stop.wait(self.cfg.serial.hello_timeout_s)
                next_t = time.monotonic()
                continue
            if ready:
                try:
                    self.link.send(P.Heartbeat(int(time.monotonic() * 1000) & 0xFFFFFFFF))
                except LinkDown:
                    pass
            else:
                self._publish_state()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t, delay = time.monotonic(), 0.0
            self._stop.wait(delay)

    def _executor(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                self._cv.wait_for(lambda: self._stop.is_set() or (
                    self._queue and self._is_ready() and not self._estop and time.monotonic() >= self._settle_until),
                    timeout=0.05)
                if self._stop.is_set():
                    break
                if not (self._queue and self._is_ready() and not self._estop and time.monotonic() >= self._settle_until):
                    continue
                item = self._queue.popleft()
                self._current = item
                if item.motion.yaw_rate_rad_s > 0:
                    self._yaw_rate = item.motion.yaw_rate_rad_s
            try:
                moved = self._run(item)
            except Exception:  # a bug here must not leave the robot without status
                log.exception("executor failed on %s", item.action.id)
                self._finish(item, "failed", "internal error in the bridge")
                moved = True
            with self._cv:
                self._current = None
                if moved:
                    self._settle_until = time.monotonic() + self.cfg.actions.settle_s
                self._cv.notify_all()

    def _finish(self, item: _Item, state: str, reason: str) -> None:
        if state == "done":
            self.stats.done += 1
        else:
            self.stats.failed += 1
            log.warning("action %s (%s) failed: %s", item.action.id, item.action.primitive, reason)
        self._status(item.action.id, state, reason)

    def _run(self, item: _Item) -> bool:
        """Run one action to its end. True if the robot may have moved (so settle after it)."""
        a, mo = item.action, item.motion
        if a.deadline_ns and a.deadline_ns <= self.clock_ns():
            self._finish(item, "failed", "deadline passed before it could start")
            return False
        cmd = P.ActionCmd(item.wire_id, int(mo.primitive), mo.effort_permille, mo.duration_ms)
        send = True
        for _cycle in range(4):  # send, or re-send after a reconnect that proved it never arrived
            if self._stop.is_set():
                self._finish(item, "failed", "bridge stopped")
                return item.sent
            if send:
                with self._cv:
                    item.boot_id = self._boot_id
                    epoch = self._epoch
                item.sent = True
                ack = self._command(cmd)
                if ack is not None and ack.code == P.AckCode.OK:
                    self._running(item)
                elif ack is not None and ack.code == P.AckCode.ESTOP:
                    self._finish(item, "failed", "e-stop latched in the Nano")
                    return False
                elif ack is not None and ack.code == P.AckCode.BAD_ARG:
                    self._finish(item, "failed", "the Nano rejected the motion's arguments")
                    return False
                elif ack is not None and ack.code == P.AckCode.BUSY:
                    self._finish(item, "failed", "the Nano was busy with another motion")
                    return False
                # DUPLICATE (an earlier send arrived, its ack was lost) or no ack: ask below.
                if ack is None or ack.code == P.AckCode.DUPLICATE:
                    outcome = self._reconcile(item)
                    if outcome == "resend":
                        continue
                    if outcome in ("done", "failed"):
                        return True
                    with self._cv:  # still running on the Nano: wait for its end on this link
                        epoch = self._epoch
            result = self._await_end(item, epoch)
            if result == "resend":
                send = True
                continue
            if result == "again":  # the link came back and the action still runs
                with self._cv:
                    epoch = self._epoch
                send = False
                continue
            return True
        self._finish(item, "failed", "the link to the Nano kept dropping during the action; not re-sent")
        return True

    def _running(self, item: _Item) -> None:
        if not item.running_published:
            item.running_published = True
            self._status(item.action.id, "running", "", item.motion.duration_ms / 1000.0)

    def _await_end(self, item: _Item, epoch: int) -> str:
        """Wait for the Nano's DONE/FAILED of ``item``. Returns 'end', 'resend' or 'again'."""
        limit = time.monotonic() + item.motion.duration_ms / 1000.0 + self.cfg.actions.done_margin_s
        with self._cv:
            while not self._stop.is_set():
                ev = self._events.get(item.wire_id)
                if ev is not None and ev[0] in (P.ActionState.DONE, P.ActionState.FAILED):
                    break
                if self._epoch != epoch or not self._is_ready():
                    ev = None
                    break
                left = limit - time.monotonic()
                if left <= 0:
                    ev = None
                    break
                self._cv.wait(min(left, 0.05))
            link_changed = self._epoch != epoch or not self._is_ready()
        if self._stop.is_set():
            self._finish(item, "failed", "bridge stopped")
            return "end"
        if ev is not None:
            self._end_from_event(item, ev[0], ev[1])
            return "end"
        if link_changed:
            outcome = self._reconcile(item)
            if outcome == "resend":
                return "resend"
            if outcome == "running":
                return "again"
            return "end"
        # Past its duration with no word from the Nano: ask, and stop it if it still runs.
        st = self._query(item.wire_id)
        if st is not None and st[0] in (P.ActionState.DONE, P.ActionState.FAILED):
            self._end_from_event(item, st[0], st[1])
            return "end"
        self._command(P.Stop())
        self._finish(item, "failed", "no completion from the Nano in time; sent STOP")
        return "end"

    def _end_from_event(self, item: _Item, state: int, reason: int) -> None:
        if state == P.ActionState.DONE:
            self._running(item)
            self._finish(item, "done", "")
        else:
            self._finish(item, "failed", FAIL_REASONS.get(reason, f"failed (reason {reason})"))

    def _reconcile(self, item: _Item) -> str:
        """After a lost ack or a reconnect: find out from the Nano what became of ``item``.
        Returns 'resend', 'running', 'done' or 'failed' (the last two already published)."""
        with self._cv:
            self._cv.wait_for(lambda: self._is_ready() or self._stop.is_set())
            if self._stop.is_set():
                return "failed"
            boot_changed = item.boot_id != self._boot_id
        if boot_changed:
            self._finish(item, "failed", "the Nano reset while the action was in flight; not re-sent")
            return "failed"
        st = self._query(item.wire_id)
        if st is None:
            with self._cv:  # the link dropped again during the query: try once more when it is back
                self._cv.wait_for(lambda: self._is_ready() or self._stop.is_set(), timeout=10.0)
            st = self._query(item.wire_id)
            if st is None:
                self._finish(item, "failed", "lost contact with the Nano; not re-sent")
                return "failed"
        state, reason = st
        if state == P.ActionState.UNKNOWN:
            self.stats.resent += 1
            return "resend"
        if state == P.ActionState.RUNNING:
            self._running(item)
            return "running"
        self._end_from_event(item, state, reason)
        return "done" if state == P.ActionState.DONE else "failed"

    # ----------------------------------------------------------------------------- outputs
    def _status(self, action_id: str, state: str, reason: str, duration_s: float = 0.0) -> None:
        try:
            self.out.status(ActionStatus(id=action_id, state=state, reason=reason, stamp_ns=self.clock_ns(),
                                         duration_s=duration_s))
        except Exception:
            log.exception("publishing cmd/status failed")

    def _publish_state(self, force: bool = False, from_nano: bool = False) -> None:
        """Publish robot/state at most at ``state_hz``. A fresh state from the Nano, which sends
        at that same rate, only needs half a period since the last: with the full period a packet
        a millisecond early was dropped and robot/state went 200 ms stale about every other
        sample (the container CI's network-cut check dated a motor stop up to 100 ms late)."""
        now = time.monotonic()
        gap = (0.5 if from_nano else 1.0) / max(self.cfg.state_hz, 1e-3)
        if not force and now - self._last_state_pub < gap:
            return
        self._last_state_pub = now
        s = self.last_state if self.link.connected else None
        with self._cv:
            current = self._current
            estop = self._estop
            hello = self._hello
        fault = self._fault if now - self._fault_t < 2.0 else ""
        if s is None:
            msg = RobotState(stamp_ns=self.clock_ns(), connected=False, estop=estop, motors=[0.0] * 4,
                             action_id=current.action.id if current else "", fault=fault or "link down")
        else:
            v, y, p = unmix(s.m0, s.m1, s.m2, s.m3)
            msg = RobotState(
                stamp_ns=self.clock_ns(), connected=self._ready, estop=estop or s.mode == P.Mode.ESTOP,
                motors=[x / 1000.0 for x in s.motors], vertical=v, yaw=y, pitch=p,
                pid_setpoint_m=s.setpoint_mm / 1000.0, pid_error_m=s.pid_error_mm / 1000.0,
                pid_output=s.pid_out / 255.0, action_id=current.action.id if current else "",
                # moving = travelling along or around the stem; the PID's pitch corrections run
                # all the time and do not count (they are what holds the robot on the stem)
                moving=abs(v) > 0.02 or abs(y) > 0.02, yaw_rate_rad_s=self._yaw_rate, fault=fault or ("watchdog" if s.mode == P.Mode.WATCHDOG else ""),
                firmware=f"{hello.fw_major}.{hello.fw_minor} boot {hello.boot_id:08x}" if hello else "")
        try:
            self.out.state(msg)
        except Exception:
            log.exception("publishing robot/state failed")
