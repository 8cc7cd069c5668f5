"""The bridge's Zenoh side: the only module of the bridge that talks to the bus.

Its topics are ``INTERFACE`` (message classes and QoS in ``common.keys.TOPICS``); ``cmd/estop``
has its own worker so an e-stop never waits behind actions, and ``sim/truth`` is published in sim
mode only. Everything else is in ``BridgeCore`` (serial side) and ``FramePump`` (camera side)."""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Callable, Optional

from common.errors import DecodeError
from common.messages import Action, EStop
from common.runtime import Interface, Service, run_service
from services.bridge.camera import make_camera
from services.bridge.config import BridgeConfig
from services.bridge.core import BridgeCore, BridgeOutputs
from services.bridge.camera_pump import FramePump
from services.bridge.simhost import SimWorld

log = logging.getLogger("bridge")

# Frames wait (this long at most) for the first robot/state: SLAM dead-reckons a view with too
# little geometry (a bare stem) on the commanded motion, which it can integrate only from a
# state sample before the frame; a first frame ahead of every state left it lost at frame 1.
FIRST_STATE_WAIT_S = 5.0

INTERFACE = Interface(inputs=("cmd/action", "cmd/estop"),
                      outputs=("cmd/status", "robot/tof", "robot/state", "camera/rgbd", "sim/truth"))  # truth: sim mode


class BridgeNode:
    """Wires a ``BridgeCore`` and a ``FramePump`` to a ``Service``. ``start``/``close`` own the
    simulated world (sim mode), the serial link and the camera."""

    def __init__(self, svc: Service, cfg: BridgeConfig):
        self.svc, self.cfg = svc, cfg
        svc.declare(INTERFACE)
        self.world: Optional[SimWorld] = None
        if cfg.mode == "sim":
            self.world = SimWorld(cfg.sim)
        status = svc.output("cmd/status")
        tof = svc.output("robot/tof")
        state = svc.output("robot/state")
        self.frames = svc.output("camera/rgbd")
        self.truth = svc.output("sim/truth") if self.world is not None and cfg.sim.truth else None
        self._state_seen = threading.Event()

        def put_state(msg) -> None:
            state.put(msg)
            self._state_seen.set()

        self._outputs = BridgeOutputs(status=status.put, tof=tof.put, state=put_state)
        self.core: Optional[BridgeCore] = None
        self.camera = make_camera(cfg.camera, self.world)
        self.pump: Optional[FramePump] = None
        self._stop = threading.Event()
        svc.ordered("cmd/action", Action, self._on_action)
        svc.ordered("cmd/estop", EStop, self._on_estop)
        svc.extra_stats = self.stats
        self.halts = 0
        self._estop_lock = threading.Lock()
        self._estop_last: tuple[int, bool] | None = None   # (stamp_ns, engaged) of the newest applied
        self._watches = [svc.bus.watch_alive(svc.keys.alive(name), self._on_alive) for name in cfg.actions.commanders]
        if cfg.actions.commanders:
            # a client-mode bridge that loses its router is not always told that the planner's
            # token went (the CI's client-mode cut: no halt in 6 s): the link's own loss stops it too
            self._watches.append(svc.bus.watch_links(self._on_link))
            svc.add_handle(self._watches[-1])

    def _on_alive(self, key: str, alive: bool) -> None:
        if alive or self.core is None:
            return
        self._halt(f"{key.rsplit('/', 1)[-1]} gone (process stopped or link to the router lost)")

    def _on_link(self, kind: str, gained: bool) -> None:
        if gained or kind != "router" or self.core is None:
            return
        self._halt("link to the router lost")

    def _halt(self, reason: str) -> None:
        # from a Zenoh callback: the stop (a serial command that waits for its ack) runs in a thread
        self.halts += 1
        threading.Thread(target=self.core.halt, args=(reason,), daemon=True, name="halt").start()

    def _on_action(self, a: Action) -> None:
        if self.core is not None:
            self.core.submit(a)

    def _on_estop(self, e: EStop) -> None:
        self._apply_estop(e, latched=False)

    def _apply_estop(self, e: EStop, *, latched: bool) -> None:
        """Apply an e-stop command once: a sender republishes the same command (same stamp) until
        it sees it in robot/state, and the latch answers it again every poll; from the latch only
        a command newer than the newest applied counts."""
        with self._estop_lock:
            if self.core is None:
                return
            last = self._estop_last
            if last is not None and e.stamp_ns and (e.stamp_ns, e.engaged) == last:
                return
            if latched and last is not None and e.stamp_ns <= last[0]:
                return
            self._estop_last = (e.stamp_ns, e.engaged)
            core = self.core
        if latched:
            log.warning("e-stop %s from the router's latch (sent while this bridge was away)",
                        "engaged" if e.engaged else "released")
        core.estop(e.engaged, e.reason or e.source)

    def _poll_latch(self) -> None:
        for _, payload in self.svc.bus.get(self.svc.keys.topic("cmd/estop"), timeout=1.0):
            try:
                msg = EStop.decode(payload)
            except DecodeError as exc:
                log.warning("bad e-stop from the latch: %s", exc)
                continue
            self._apply_estop(msg, latched=True)

    def start(self) -> None:
        cfg = self.cfg
        if self.camera is not None and self.world is not None:
            self.camera.open()  # the simulated camera's first render is slow: before the link starts
        if self.world is not None:
            port = self.world.start()
            cfg = dataclasses.replace(cfg, serial=dataclasses.replace(cfg.serial, port=port))
        self.core = BridgeCore(cfg, self._outputs).start()
        if cfg.actions.estop_latch_poll_s > 0:
            self._poll_latch()   # before any action can run: an e-stop held for this robot applies first
            self.svc.every(cfg.actions.estop_latch_poll_s, self._poll_latch, name="estop-latch")
        if self.camera is not None:
            self.pump = FramePump(self.camera, cfg.camera.rate_hz, self.frames.put,
                                  on_truth=self.truth.put if self.truth is not None else None,
                                  rgb_codec=cfg.camera.rgb_codec, depth_codec=cfg.camera.depth_codec)
            pump = self.pump

            def run_camera() -> None:
                deadline = time.monotonic() + FIRST_STATE_WAIT_S
                while not self._state_seen.wait(0.05):
                    if self._stop.is_set():
                        return
                    if time.monotonic() > deadline:
                        log.warning("no robot/state from the Nano within %.0f s; the camera starts anyway "
                                    "(SLAM has no commanded motion until it comes)", FIRST_STATE_WAIT_S)
                        break
                pump.run(self._stop)

            self.svc.spawn(run_camera, name="camera")

    def close(self) -> None:
        self._stop.set()
        if self.core is not None:
            self.core.close()
        if self.camera is not None:
            self.camera.close()
        if self.world is not None:
            self.world.stop()

    def stats(self) -> dict:
        out: dict = {"mode": self.cfg.mode}
        if self.core is not None:
            out["core"] = self.core.stats.as_dict()
            out["link"] = self.core.link.stats.as_dict()
            out["parser"] = self.core.link.parser.stats.as_dict()
            out["ready"] = self.core.ready
            out["estop"] = self.core.estopped
            out["halts"] = self.halts
        if self.pump is not None:
            out["camera"] = {"source": self.camera.name if self.camera else "", **self.pump.stats.as_dict()}
        return out


def build(svc: Service, cfg: BridgeConfig) -> Callable[[], None]:
    node = BridgeNode(svc, cfg)

    def main() -> None:
        node.start()
        try:
            while not svc.wait(0.2):
                pass
        finally:
            node.close()
    return main


def main(argv: list[str] | None = None) -> int:
    return run_service("bridge", BridgeConfig, build, argv,
                       description=EXAMPLES + "\n" + DESCRIPTION)


DESCRIPTION = """The robot-side service: the serial link to the Nano (actions, e-stop, ToF and motor
telemetry) and the camera (camera/rgbd). Settings: services/bridge/README.md."""

EXAMPLES = """examples:
  python -m services.bridge --set serial.port=/dev/ttyUSB0 --set camera.source=realsense
  python -m services.bridge --set mode=sim --set sim.plant=bench_16mm      # simulated robot and Nano
  python -m services.bridge --set mode=sim --set sim.firmware=native       # C++ firmware host build
  python -m services.bridge --set camera.source=tum --set camera.path=data/rgbd_dataset_freiburg1_xyz
  python -m services.bridge --set serial.port=socket://rig:7000 --set camera.source=none
"""
