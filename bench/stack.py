"""The whole live stack on the simulator at the camera's rate: what each service costs and keeps up with.

examples:
  python -m bench.stack                              # 30 Hz camera, 30 s window, table
  python -m bench.stack --seconds 60 --json          # JSON: one row per process and the latencies
  python -m bench.stack --camera-hz 30 --segment-hz 15
  python bench/stack.py --plant dracaena --seconds 30

Starts the router and the five services as ``stembot demo`` does (``app.mission.mission_services``:
the bridge in sim mode hosting the plant, the robot and the emulated Nano, SLAM starting from the
robot's nominal start pitched as its ToF measures), with the camera at ``--camera-hz`` and the segmenter capped at
``--segment-hz`` (default: the camera's rate, i.e. uncapped). No goal is sent: the robot holds
still on the stem, so the figures are the perception stack's, not the planner's search.

After the stack is up (every service alive, a pose and a map delta seen) and ``--warmup`` s more,
it measures over ``--seconds``. For each service process it pairs the first and the last
``ServiceInfo`` (``info/<service>``, every 2 s) of the window with that process's CPU time read
from ``/proc/<pid>/stat`` when each info arrived, so the counts and the CPU cover one interval:

- ``cpu_ms_per_frame``: CPU time over the frames it produced (bridge: frames published; slam:
  poses; segmenter: labels; mapper: labelled frames fused; planner: map deltas taken in);
- ``cores`` and ``share_%``: CPU seconds per second, and that over ``--cores`` (the robot's 2);
- ``in_hz``: arrivals on its main input (taken + dropped), ``out_hz``: its main output;
- ``dropped``: main-input samples overwritten (a ``latest`` slot) or refused (a full FIFO) in the
  window, plus the mapper's own dropped observations;
- ``cores_at_target``: CPU per frame times the rate issue 24 asks of the stage (camera rate for
  the bridge and SLAM, ``--label-target-hz`` for the segmenter, the mapper and the planner): on a
  shared machine the rates show the contention, this what the two cores would have to hold.

The router and this process are rows too (CPU only): they share the same cores. Latency is
measured here, on the same host's clock: arrival of a pose / labels minus their ``stamp_ns``
(the frame's capture stamp), and arrival of the first map delta with ``frame_seq = n`` minus
frame n's capture stamp (from its pose or labels). Only the messages' maps are unpacked
(``common.codec.read_map``), never their images, so this process costs little.

The machine may be shared: the load average (``os.getloadavg``) before and after is printed.
"""

from __future__ import annotations

import os
import sys

if __package__ in (None, ""):  # run as a file: the repository, not bench/, comes first on the path
    _here = os.path.dirname(os.path.abspath(__file__))
    sys.path = [p for p in sys.path if os.path.abspath(p or ".") != _here]
    sys.path.insert(0, os.path.dirname(_here))

import argparse
import json
import math
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: each service's main input and output topic: what "a frame" is for its rates and CPU per frame
MAIN_TOPICS: dict[str, tuple[str | None, str]] = {
    "bridge": (None, "camera/rgbd"),
    "slam": ("camera/rgbd", "slam/pose"),
    "segmenter": ("camera/rgbd", "semantics/labels"),
    "mapper": ("semantics/labels", "map/delta"),
    "planner": ("map/delta", "planner/status"),
}
SERVICES = tuple(MAIN_TOPICS)


@dataclass
class StackBenchConfig:
    """One run of the bench."""

    plant: str = "dracaena"        # a paper preset (tuned on): the rates, not a tuned figure, are measured
    seed: int = 0
    camera_hz: float = 30.0        # the D405's lowest full rate
    segment_hz: float | None = None  # the segmenter's cap; None: the camera's rate (uncapped)
    seconds: float = 30.0          # the measuring window
    warmup_s: float = 4.0          # after the first pose and map delta, before the window opens
    startup_timeout_s: float = 120.0
    cores: int = 2                 # the robot's compute budget the shares are of
    label_target_hz: float = 15.0  # issue 24's segmenter target: the mapper fuses every labelled frame
    out_dir: str = ""              # service logs and resume files ("" = a temporary folder)


# -- CPU time ---------------------------------------------------------------------------------
_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process (all its threads) from ``/proc/<pid>/stat``; None if gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            raw = fh.read().decode()
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2:].split()  # the command name may hold spaces: cut after it
    return (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime (fields 14 and 15 of stat)


# -- what the bench sees on the bus ------------------------------------------------------------
@dataclass
class InfoSample:
    """One ``ServiceInfo`` with the CPU time of its process when it arrived."""

    t: float                       # arrival, monotonic s
    stamp_ns: int
    pid: int
    stats: dict
    cpu_s: float | None


@dataclass
class Observer:
    """Collects infos and message stamps from Zenoh callbacks (thread-safe)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    infos: dict[str, list[InfoSample]] = field(default_factory=dict)
    capture_ns: dict[int, int] = field(default_factory=dict)   # frame seq -> capture stamp
    window: tuple[float, float] | None = None                   # monotonic (open, close)
    pose_ms: list[float] = field(default_factory=list)
    labels_ms: list[float] = field(default_factory=list)
    map_ms: list[float] = field(default_factory=list)
    fused: set[int] = field(default_factory=set)                 # frame seqs with a delta (window)
    labelled: set[int] = field(default_factory=set)              # frame seqs labelled (window)
    posed: set[int] = field(default_factory=set)
    first_pose: bool = False
    first_delta: bool = False

    def in_window(self, t: float) -> bool:
        return self.window is not None and self.window[0] <= t <= self.window[1]

    def on_info(self, name: str, stamp_ns: int, pid: int, stats: dict) -> None:
        sample = InfoSample(time.monotonic(), stamp_ns, pid, stats, cpu_seconds(pid) if pid else None)
        with self.lock:
            self.infos.setdefault(name, []).append(sample)

    def on_stamped(self, kind: str, seq: int, stamp_ns: int) -> None:
        now_ns, t = time.time_ns(), time.monotonic()
        with self.lock:
            self.capture_ns.setdefault(seq, stamp_ns)
            if kind == "pose":
                self.first_pose = True
            if not self.in_window(t):
                return
            (self.pose_ms if kind == "pose" else self.labels_ms).append((now_ns - stamp_ns) / 1e6)
            (self.posed if kind == "pose" else self.labelled).add(seq)

    def on_delta(self, frame_seq: int) -> None:
        now_ns, t = time.time_ns(), time.monotonic()
        with self.lock:
            self.first_delta = True
            if frame_seq < 0 or frame_seq in self.fused or not self.in_window(t):
                return
            self.fused.add(frame_seq)
            stamp = self.capture_ns.get(frame_seq)
            if stamp is not None:
                self.map_ms.append((now_ns - stamp) / 1e6)


def subscribe(bus, keys, obs: Observer) -> list[object]:
    """Subscribers that unpack only each message's map (no image is decoded here)."""
    from common.codec import read_map
    from common.errors import DecodeError
    from common.messages import ServiceInfo

    def header(payload: bytes) -> dict | None:
        try:
            return read_map(payload, "bench")[0]
        except DecodeError:
            return None

    def stamped(kind: str):
        def cb(key: str, payload: bytes) -> None:
            m = header(payload)
            if m is not None and "seq" in m and "stamp_ns" in m:
                obs.on_stamped(kind, int(m["seq"]), int(m["stamp_ns"]))
        return cb

    def delta(key: str, payload: bytes) -> None:
        m = header(payload)
        if m is not None:
            obs.on_delta(int(m.get("frame_seq", -1)))

    def info(key: str, payload: bytes) -> None:
        try:
            m = ServiceInfo.decode(payload)
        except DecodeError:
            return
        obs.on_info(m.name, m.stamp_ns, m.pid, m.stats)

    return [bus.subscribe(keys.topic("slam/pose"), stamped("pose")),
            bus.subscribe(keys.topic("semantics/labels"), stamped("labels")),
            bus.subscribe(keys.topic("map/delta"), delta),
            bus.subscribe(keys.info_all, info)]


# -- the figures -------------------------------------------------------------------------------
def _topic(stats: dict, side: str, topic: str | None) -> dict:
    return (stats.get(side) or {}).get(topic, {}) if topic else {}


def _extra_dropped(name: str, stats: dict) -> int:
    return int((stats.get("mapper") or {}).get("dropped_observations", 0)) if name == "mapper" else 0


def service_row(name: str, samples: list[InfoSample], window: tuple[float, float], cores: int,
                frames_out: int | None = None) -> dict[str, Any]:
    """One service's figures from its first and last info inside ``window`` (NaN without two).

    ``frames_out`` replaces the output count for CPU per frame (the mapper: labelled frames fused,
    counted by their ``frame_seq``, since one fusion may send several deltas)."""
    inside = [s for s in samples if window[0] <= s.t <= window[1] and s.cpu_s is not None]
    nan = float("nan")
    row: dict[str, Any] = {"service": name, "cpu_ms_per_frame": nan, "cores": nan, "share_%": nan,
                           "in_hz": nan, "out_hz": nan, "dropped": nan, "interval_s": nan}
    if len(inside) < 2 or inside[0].pid != inside[-1].pid:
        return row  # fewer than two infos, or the process was restarted within the window
    a, b = inside[0], inside[-1]
    dt = (b.stamp_ns - a.stamp_ns) / 1e9
    if dt <= 0:
        return row
    topic_in, topic_out = MAIN_TOPICS.get(name, (None, None))
    ia, ib = _topic(a.stats, "inputs", topic_in), _topic(b.stats, "inputs", topic_in)
    oa, ob = _topic(a.stats, "outputs", topic_out), _topic(b.stats, "outputs", topic_out)
    taken = ib.get("count", 0) - ia.get("count", 0)
    dropped = ib.get("dropped", 0) - ia.get("dropped", 0) + _extra_dropped(name, b.stats) - _extra_dropped(name, a.stats)
    out = ob.get("count", 0) - oa.get("count", 0)
    cpu = b.cpu_s - a.cpu_s  # type: ignore[operator]
    per = frames_out if frames_out is not None else (taken if name == "planner" else out)
    row.update({
        "cpu_ms_per_frame": 1000 * cpu / per if per > 0 else nan,
        "cores": cpu / dt, "share_%": 100 * cpu / dt / cores,
        "in_hz": (taken + dropped) / dt if topic_in else nan, "out_hz": out / dt,
        "dropped": dropped if topic_in else nan, "interval_s": dt,
    })
    return row


def cpu_row(name: str, cpu_a: float | None, cpu_b: float | None, dt: float, cores: int) -> dict[str, Any]:
    """A process that publishes no info (the router, this bench): CPU only."""
    nan = float("nan")
    cpu = (cpu_b - cpu_a) if cpu_a is not None and cpu_b is not None else nan
    return {"service": name, "cpu_ms_per_frame": nan, "cores": cpu / dt, "share_%": 100 * cpu / dt / cores,
            "in_hz": nan, "out_hz": nan, "dropped": nan, "interval_s": dt}


def target_rates(cfg: StackBenchConfig) -> dict[str, float]:
    """The rate each service must sustain for issue 24 point 2: every camera frame posed, labels at
    ``label_target_hz`` and every labelled frame fused (and taken in by the planner)."""
    return {"bridge": cfg.camera_hz, "slam": cfg.camera_hz, "segmenter": cfg.label_target_hz,
            "mapper": cfg.label_target_hz, "planner": cfg.label_target_hz}


def add_projection(rows: list[dict[str, Any]], targets: dict[str, float]) -> None:
    """``cores_at_target``: the measured CPU per frame times the target rate. On a shared machine the
    rates show the contention, CPU per frame much less: this says what the budget would have to hold."""
    for r in rows:
        hz = targets.get(r["service"])
        r["target_hz"] = hz if hz is not None else float("nan")
        r["cores_at_target"] = r["cpu_ms_per_frame"] * hz / 1000 if hz is not None else float("nan")


def latency_rows(obs: Observer) -> list[dict[str, Any]]:
    rows = []
    for path, values in (("capture -> pose", obs.pose_ms), ("capture -> labels", obs.labels_ms),
                         ("capture -> map", obs.map_ms)):
        v = np.asarray(values, dtype=float)
        rows.append({"path": path, "n": int(v.size),
                     "p50_ms": float(np.percentile(v, 50)) if v.size else float("nan"),
                     "p95_ms": float(np.percentile(v, 95)) if v.size else float("nan")})
    return rows


# -- the run -----------------------------------------------------------------------------------
def run(cfg: StackBenchConfig) -> dict[str, Any]:
    """Start the stack, wait for it, measure one window, stop it; the report as plain data."""
    from app.launcher import Launcher
    from app.mission import MissionConfig, build_mission, mission_services
    from common.bus import ZenohBus
    from common.errors import StembotError
    from common.session import BusSettings, free_port, open_session

    out_dir = cfg.out_dir or tempfile.mkdtemp(prefix="stembot-bench-stack-")
    seg_hz = cfg.segment_hz if cfg.segment_hz is not None else cfg.camera_hz
    mcfg = MissionConfig(plant=cfg.plant, seed=cfg.seed, out_dir=out_dir, camera_rate_hz=cfg.camera_hz,
                         segment_rate_hz=seg_hz, restart=False, quiet=True)
    plant, mission, T0 = build_mission(mcfg)
    os.makedirs(out_dir, exist_ok=True)
    port = free_port()
    obs = Observer()
    load_before = os.getloadavg()
    with Launcher(mission_services(mcfg, mission, T0), listen=f"tcp/127.0.0.1:{port}", restart=False,
                  log_dir=os.path.join(out_dir, "logs"),
                  env={"STEMBOT_LOG": os.environ.get("STEMBOT_LOG", "WARNING")}) as launcher:
        launcher.start_all()
        settings = BusSettings(mode="client", connect=[launcher.endpoint], multicast=False)
        with open_session(settings) as session:
            bus = ZenohBus(session)
            subs = subscribe(bus, settings.keys, obs)
            deadline = time.monotonic() + cfg.startup_timeout_s
            while not (obs.first_pose and obs.first_delta and set(obs.infos) >= set(SERVICES)):
                dead = [n for n, up in launcher.alive().items() if not up]
                if dead:
                    raise StembotError(f"{', '.join(dead)} exited during start-up (logs in {out_dir}/logs)")
                if time.monotonic() > deadline:
                    raise StembotError(f"the stack was not up within {cfg.startup_timeout_s:.0f} s "
                                       f"(pose {obs.first_pose}, map {obs.first_delta}, infos {sorted(obs.infos)})")
                time.sleep(0.2)
            time.sleep(cfg.warmup_s)
            others = {"router": launcher.router.pid if launcher.router else 0, "bench": os.getpid()}
            cpu_a = {n: cpu_seconds(p) for n, p in others.items()}
            t0 = time.monotonic()
            with obs.lock:
                obs.window = (t0, float("inf"))
            time.sleep(cfg.seconds)
            t1 = time.monotonic()
            cpu_b = {n: cpu_seconds(p) for n, p in others.items()}
            with obs.lock:
                obs.window = (t0, t1)
            dead = [n for n, up in launcher.alive().items() if not up]
            for s in subs:
                s.undeclare()  # type: ignore[attr-defined]
    load_after = os.getloadavg()
    with obs.lock:
        rows = [service_row(n, obs.infos.get(n, []), (t0, t1), cfg.cores,
                            frames_out=len(obs.fused) if n == "mapper" else None) for n in SERVICES]
        rows += [cpu_row(n, cpu_a[n], cpu_b[n], t1 - t0, cfg.cores) for n in others]
        add_projection(rows, target_rates(cfg))
        latency = latency_rows(obs)
        coverage = {"frames_posed": len(obs.posed), "frames_labelled": len(obs.labelled),
                    "labelled_frames_fused": len(obs.labelled & obs.fused)}
    total = sum(r["cores"] for r in rows if math.isfinite(r["cores"]))
    needed = sum(r["cores_at_target"] for r in rows if math.isfinite(r["cores_at_target"]))
    return {"config": asdict(cfg) | {"segment_hz": seg_hz}, "window_s": t1 - t0, "services": rows,
            "latency": latency, "coverage": coverage, "total_cores": total, "cores_at_target": needed,
            "loadavg_before": list(load_before), "loadavg_after": list(load_after), "exited": dead,
            "cpu_count": os.cpu_count(), "out_dir": out_dir}


def render(report: dict[str, Any]) -> str:
    from cli.format import table

    c = report["config"]
    cov = report["coverage"]
    lines = [f"stack on {c['plant']} (seed {c['seed']}), camera {c['camera_hz']:g} Hz, segmenter cap "
             f"{c['segment_hz']:g} Hz, robot holding still; window {report['window_s']:.1f} s; shares of "
             f"{c['cores']} cores", "",
             table(report["services"], ["service", "cpu_ms_per_frame", "cores", "share_%", "in_hz", "out_hz",
                                        "dropped", "interval_s", "target_hz", "cores_at_target"],
                   align="right", floats=".2f", missing="-"),
             "", f"all processes together: {report['total_cores']:.2f} cores "
                 f"({100 * report['total_cores'] / c['cores']:.0f} % of {c['cores']}); at the target rates the "
                 f"services would need {report['cores_at_target']:.2f} cores", "",
             table(report["latency"], ["path", "n", "p50_ms", "p95_ms"], align="right", floats=".1f", missing="-"),
             "", f"in the window: {cov['frames_posed']} frames posed, {cov['frames_labelled']} labelled, "
                 f"{cov['labelled_frames_fused']} of those fused",
             f"load average (1, 5, 15 min) before {' '.join(f'{v:.2f}' for v in report['loadavg_before'])}, "
             f"after {' '.join(f'{v:.2f}' for v in report['loadavg_after'])} on {report['cpu_count']} CPUs"]
    if report["exited"]:
        lines.append(f"exited during the window: {', '.join(report['exited'])} (logs in {report['out_dir']}/logs)")
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.stack", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plant", default=StackBenchConfig.plant)
    p.add_argument("--seed", type=int, default=StackBenchConfig.seed)
    p.add_argument("--camera-hz", type=float, default=StackBenchConfig.camera_hz)
    p.add_argument("--segment-hz", type=float, default=None, help="segmenter cap (default: the camera's rate)")
    p.add_argument("--seconds", type=float, default=StackBenchConfig.seconds, help="measuring window")
    p.add_argument("--warmup", type=float, default=StackBenchConfig.warmup_s)
    p.add_argument("--startup-timeout", type=float, default=StackBenchConfig.startup_timeout_s)
    p.add_argument("--label-target-hz", type=float, default=StackBenchConfig.label_target_hz,
                   help="labels per second the projection asks of segmenter, mapper and planner")
    p.add_argument("--cores", type=int, default=StackBenchConfig.cores, help="the budget the shares are of")
    p.add_argument("--out", default="", help="folder for the service logs (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    a = p.parse_args(argv)
    if a.seconds <= 0 or a.camera_hz <= 0 or a.cores <= 0:
        p.error("--seconds, --camera-hz and --cores must be > 0")
    from common.errors import StembotError

    cfg = StackBenchConfig(plant=a.plant, seed=a.seed, camera_hz=a.camera_hz, segment_hz=a.segment_hz,
                           seconds=a.seconds, warmup_s=a.warmup, startup_timeout_s=a.startup_timeout,
                           cores=a.cores, label_target_hz=a.label_target_hz, out_dir=a.out)
    try:
        report = run(cfg)
    except StembotError as exc:
        print(f"bench.stack: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(_json_safe(report)) if a.json else render(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
