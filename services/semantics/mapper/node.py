"""The mapper on the bus: the only module of the package that talks to it.

Inputs (each in order, through the runtime's FIFO inputs, so a frame whose labels come a second
later is still there when they do): ``camera/rgbd``, ``slam/pose``, ``semantics/labels``,
``slam/trajectory``. The input handlers only match messages by seq (cheap, under a lock); the
fusion runs in one worker thread, which takes complete observations from a short queue (when the
tree cannot keep up, the oldest waiting observation is dropped and counted, never a backlog).

Outputs: ``map/delta`` (reliable, one per fusion, the first of each epoch ``full``), and the
``map/snapshot`` queryable (parameters: ``occupied=1`` leaves free voxels out).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from typing import Callable

from common.durable import write_atomic
from common.errors import DecodeError, StembotError
from common.messages import Frame, Labels, MapSnapshot, Pose, Trajectory
from common.runtime import Interface, Service
from services.semantics.mapper.config import MapperConfig
from services.semantics.mapper.mapper import Mapper

INTERFACE = Interface(inputs=("camera/rgbd", "slam/pose", "semantics/labels", "slam/trajectory"),
                      outputs=("map/delta", "map/snapshot"))
QUEUE = 4  # complete observations waiting for the fusion worker


class SnapshotUnavailable(StembotError):
    """No mapper answered the ``map/snapshot`` query in time."""


class MapperNode:
    """Glue between the bus and a ``Mapper``."""

    def __init__(self, service: Service, config: MapperConfig, mapper: Mapper | None = None) -> None:
        self.service = service
        service.declare(INTERFACE)
        self.mapper = mapper or Mapper(config)
        self.lock = threading.Lock()
        self.jobs: deque = deque()
        self.dropped = 0
        self._wake = threading.Condition()
        self.delta_out = service.output("map/delta", "state")
        service.ordered("camera/rgbd", Frame, lambda m: self._accept(self.mapper.accept_frame, m), maxsize=64)
        service.ordered("slam/pose", Pose, lambda m: self._accept(self.mapper.accept_pose, m))
        service.ordered("semantics/labels", Labels, lambda m: self._accept(self.mapper.accept_labels, m))
        service.ordered("slam/trajectory", Trajectory, self._on_trajectory)
        service.queryable("map/snapshot", self.snapshot)
        service.extra_stats = self._stats
        self.resume_file = config.resume_file
        self._resume_every = config.resume_every_s
        # The first fusion saves at once: a mapper killed within ``resume_every_s`` of its first
        # fusion otherwise left no file, and its restart started from an empty map (seen in the
        # kill-a-service mission: the planner then found 3 reachable states and no goal).
        self._saved_t = -float("inf")
        if self.resume_file:
            self._resume()

    def _resume(self) -> None:
        """Start from the map in ``resume_file`` when there is a usable one (else: empty, logged)."""
        path = self.resume_file
        if not os.path.exists(path):
            return
        try:
            with open(path, "rb") as fh:
                snap = MapSnapshot.decode(fh.read())
            tree = self.mapper.tree
            if abs(snap.resolution - tree.resolution) > 1e-9 or list(snap.classes) != self.mapper.classes:
                raise StembotError(f"map of {snap.resolution} m, classes {snap.classes}; this mapper has "
                                   f"{tree.resolution} m, {self.mapper.classes}")
            tree.set_voxels(snap.keys, snap.logodds)
        except (OSError, DecodeError, StembotError, ValueError) as exc:
            self.service.log.warning("ignoring resume map %s: %s (starting with an empty map)", path, exc)
            return
        self.service.log.info("resuming from the map in %s: %d voxels", path, len(snap.keys))

    def _save(self, force: bool = False) -> None:
        """Write the whole map to ``resume_file`` (atomically) at most every ``resume_every_s``."""
        if not self.resume_file or (not force and time.monotonic() - self._saved_t < self._resume_every):
            return
        self._saved_t = time.monotonic()
        with self.lock:
            snap = self.mapper.snapshot()
        try:
            write_atomic(self.resume_file, lambda fh: fh.write(snap.encode()))
        except OSError as exc:
            self.service.log.warning("could not write the resume map %s: %s", self.resume_file, exc)

    def _stats(self) -> dict:
        # the stats thread reads the tree while the fusion worker grows it: under the same lock
        with self.lock:
            info = self.mapper.info()
        return {"mapper": {**info, "dropped_observations": self.dropped}}

    def _accept(self, accept: Callable, msg) -> None:
        with self.lock:
            ready = accept(msg)
        for obs in ready:
            self._push(("fuse", obs))

    def _on_trajectory(self, traj: Trajectory) -> None:
        self._push(("trajectory", traj))

    def _push(self, job: tuple) -> None:
        with self._wake:
            if job[0] == "trajectory":  # absolute poses: a newer trajectory supersedes a waiting one
                self.jobs = deque(j for j in self.jobs if j[0] != "trajectory")
            if job[0] == "fuse" and sum(j[0] == "fuse" for j in self.jobs) >= QUEUE:
                for i, j in enumerate(self.jobs):
                    if j[0] == "fuse":
                        del self.jobs[i]
                        self.dropped += 1
                        break
            self.jobs.append(job)
            self._wake.notify()

    def step(self, timeout: float = 0.5) -> bool:
        """Run one job (a fusion or a re-integration) and publish its deltas; False if none came."""
        with self._wake:
            if not self.jobs:
                self._wake.wait(timeout)
            if not self.jobs:
                return False
            kind, payload = self.jobs.popleft()
        t0 = time.perf_counter()
        with self.lock:
            deltas = self.mapper.fuse_ready([payload]) if kind == "fuse" else self.mapper.on_trajectory(payload)
        if kind == "trajectory":  # seconds of work during which no delta goes out: worth a line
            self.service.log.info("re-integrated %d stored observations under %d corrected keyframes in %.2f s "
                                  "(epoch %d)", len(self.mapper.store), len(payload.seqs),
                                  time.perf_counter() - t0, self.mapper.epoch)
        for d in deltas:
            self.delta_out.put(d)
        self._save()
        return True

    def snapshot(self, params: str) -> MapSnapshot:
        occupied = "occupied=1" in (params or "") or "occupied=true" in (params or "")
        with self.lock:
            return self.mapper.snapshot(occupied_only=occupied)

    def run(self) -> None:
        with self.lock:
            opening = self.mapper.open_epoch()
        self.delta_out.put(opening)
        while not self.service.stopping:
            self.step()


def build(service: Service, config: MapperConfig) -> Callable[[], None]:
    """``run_service`` hook: declare inputs and outputs, return the worker loop."""
    return MapperNode(service, config).run


def fetch_snapshot(bus, keys, *, occupied_only: bool = False, timeout: float = 10.0) -> MapSnapshot:
    """Ask a running mapper for its ``map/snapshot`` (for the CLI and for late joiners)."""
    key = keys.topic("map/snapshot") + ("?occupied=1" if occupied_only else "")
    replies = bus.get(key, timeout=timeout)
    if not replies:
        raise SnapshotUnavailable(f"no mapper answered {keys.topic('map/snapshot')} within {timeout} s")
    errors = []
    for _, payload in replies:
        try:
            return MapSnapshot.decode(payload)
        except DecodeError as exc:
            errors.append(str(exc))
    raise DecodeError("; ".join(errors))
