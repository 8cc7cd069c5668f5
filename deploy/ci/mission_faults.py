"""The simulated mission in containers, with faults injected while it runs (deploy/ci-docker.sh).

The compose ``sim`` profile runs the router, the simulated robot (bridge) and the perception
services in containers; this script is the operator's laptop: it joins the router through its
published port (``stembot demo --attach``'s ``run_mission``), sends the goal and, while the
robot climbs, injects three faults and checks what the issue asks of each:

1. ``docker network disconnect`` of the bridge from the robot network while the motors run
   (after ``--warmup-steps`` actions): the motors stop within ``--max-stop-ms`` (500) and stay
   stopped, measured from the bridge's own robot/state (read inside its container,
   deploy/ci/robot_probe.py); after reconnecting, the mission goes on.
2. ``docker compose stop slam`` ``--between-steps`` actions later: no further motion actions,
   the motors stay stopped; ``docker compose start slam``: the mission resumes (new actions,
   from SLAM's resume file).
3. after the mission (a restarted mapper starts from an empty map, which would leave the robot
   without the rest of its way), ``docker compose restart mapper``: the planner resynchronises
   from the snapshot: the map it holds (its ``info`` ``map`` = (epoch, seq)) is the restarted
   mapper's new epoch and keeps up with the mapper's own (epoch, seq). A replica at a version
   equals the mapper's map at that version by construction (ordered deltas, float32 log-odds:
   tests/mapper/test_mapper_sharing.py).

It also checks that the two networks reach each other only through the router. The mission
must reach its goal (``--no-faults``: a plain mission, the CI's first run), unless
``--goal-optional`` (the CI's second run: the faults' checks alone decide; the planner may
give a goal up as unreachable after SLAM restarts from its resume file). Prints a table and
writes ``--out``/mission.json or faults.json; exits 0 only when everything required passed.

    .venv/bin/python deploy/ci/mission_faults.py --router tcp/127.0.0.1:17447
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from cli.format import table  # noqa: E402
from app.mission import MissionConfig, MissionLog, run_mission  # noqa: E402
from common.session import BusSettings  # noqa: E402


def sh(*cmd: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if check and out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr.strip()[-400:]}")
    return out


@dataclass
class Check:
    name: str
    ok: bool | None = None  # None: not reached
    detail: str = ""
    figures: dict = field(default_factory=dict)


class Faults:
    """A state machine driven by ``run_mission``'s ``on_running`` hook (called every ~0.2 s)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.compose = ["docker", "compose", "--project-directory", str(ROOT), "-p", args.project, "--profile", "sim"]
        self.phase = "warmup"
        self.t_phase = time.monotonic()
        self.mark = 0  # steps at the start of a phase
        self.checks = {n: Check(n) for n in ("networks isolated", "slam stopped: no actions, motors stopped",
                                             "slam back: mission resumes", "mapper restart: planner resyncs",
                                             "robot network cut: motors stop", "robot network back: mission resumes")}
        self.probe: subprocess.Popen | None = None
        self.probe_lines: list[dict] = []
        self.events: list[str] = []
        self.tof_routed: list[float] = []  # wall times robot/tof samples arrived through the router

    # -- helpers -------------------------------------------------------------------------------
    def container(self, service: str) -> str:
        return sh(*self.compose, "ps", "-q", service).stdout.strip()

    def say(self, text: str) -> None:
        line = f"[faults {time.strftime('%H:%M:%S')}] {text}"
        self.events.append(line)
        print(line, flush=True)

    def go(self, phase: str, log: MissionLog) -> None:
        self.phase, self.t_phase = phase, time.monotonic()
        self.mark = self.steps(log)
        self.say(f"phase {phase}")

    @staticmethod
    def steps(log: MissionLog) -> int:
        with log.lock:
            return sum(1 for _, a in log.actions if a.primitive != "STOP")

    @staticmethod
    def moves_after(log: MissionLog, t: float) -> list:
        with log.lock:
            return [a for ta, a in log.actions if ta > t and a.primitive != "STOP"]

    def fail_phase(self, name: str, detail: str, log: MissionLog, next_phase: str) -> None:
        self.checks[name].ok, self.checks[name].detail = False, detail
        self.say(f"FAILED {name}: {detail}")
        self.diagnose(log)
        self.go(next_phase, log)

    # -- network isolation (once, before the faults) ----------------------------------------------
    def check_isolation(self) -> None:
        c = self.checks["networks isolated"]
        net = f"{self.args.project}_perception"
        slam_ip = sh("docker", "inspect", "-f", "{{(index .NetworkSettings.Networks \"" + net + "\").IPAddress}}",
                     self.container("slam")).stdout.strip()
        probe = ("import socket,sys\n"
                 "def tcp(h,p):\n"
                 "  s=socket.socket(); s.settimeout(3)\n"
                 "  try: s.connect((h,p)); return 'open'\n"
                 "  except ConnectionRefusedError: return 'refused'\n"
                 "  except OSError as e: return 'unreachable'\n"
                 "print(tcp('router',7447), tcp(sys.argv[1],7447))\n")
        out = sh("docker", "exec", self.container("sim"), "python", "-c", probe, slam_ip).stdout.split()
        # the router answers; slam's address is not even refused: no route between the networks
        c.ok = out == ["open", "unreachable"]
        c.detail = f"from the robot side: router {out[0]}, slam ({slam_ip}) {out[1]}"
        self.say(f"isolation: {c.detail}")

    # -- the hook -------------------------------------------------------------------------------
    def __call__(self, stack, log: MissionLog) -> None:
        a, now = self.args, time.monotonic()
        steps = self.steps(log)
        if self.phase == "warmup":
            # the probe first: the bridge's peer session finds its listener within a few seconds
            # (a client-mode bridge has no listener for it: its own log dates its halt instead)
            if not a.client_bridge:
                self.start_probe()
            self.go("net_wait", log)
        elif self.phase == "slam_wait":
            if steps >= self.mark + a.between_steps:
                self.say("docker compose stop slam")
                sh(*self.compose, "stop", "slam")
                self.t_down = time.monotonic()
                self.go("slam_down", log)
            elif now - self.t_phase > a.phase_timeout_s:
                self.fail_phase("slam stopped: no actions, motors stopped", "no actions to stop", log, "done")
        elif self.phase == "slam_down":
            if now - self.t_down >= a.hold_s:
                c = self.checks["slam stopped: no actions, motors stopped"]
                grace = self.t_down + a.grace_s
                moves = self.moves_after(log, grace)
                with log.lock:
                    moving = [t for t, m in log.robot if t > grace and m]
                    samples = sum(1 for t, _ in log.robot if t > grace)
                c.ok = not moves and not moving and samples > 0
                c.figures = {"actions_after": len(moves), "moving_samples": len(moving), "state_samples": samples}
                c.detail = (f"{len(moves)} motion actions and {len(moving)} of {samples} robot/state samples moving "
                            f"between {a.grace_s:g} s and {a.hold_s:g} s after slam stopped")
                self.say(c.detail)
                self.say("docker compose start slam")
                sh(*self.compose, "start", "slam")
                self.t_up = time.monotonic()
                self.go("slam_back", log)
        elif self.phase == "slam_back":
            moves = self.moves_after(log, self.t_up)
            if len(moves) >= 2:
                c = self.checks["slam back: mission resumes"]
                c.ok, c.detail = True, f"{len(moves)} actions within {now - self.t_up:.0f} s of slam's start"
                c.figures = {"resume_s": round(now - self.t_up, 1)}
                self.say(c.detail)
                self.go("done", log)
            elif now - self.t_phase > a.phase_timeout_s:
                self.fail_phase("slam back: mission resumes", f"no actions within {a.phase_timeout_s:g} s", log, "done")
        elif self.phase == "net_wait":
            with log.lock:
                recent = log.robot[-1] if log.robot else (0.0, False)
            probed = a.client_bridge or any("stamp_ns" in x for x in self.probe_lines)
            if recent[1] and now - recent[0] < 0.15 and steps >= a.warmup_steps and probed:
                self.cut_network()
                self.go("net_down", log)
            elif now - self.t_phase > a.phase_timeout_s:
                self.fail_phase("robot network cut: motors stop", "the robot never moved", log, "done")
        elif self.phase == "net_down":
            if now - self.t_phase >= a.hold_s:
                self.judge_cut(log)
                self.say("docker network connect (robot network back)")
                sh("docker", "network", "connect", "--alias", "sim", f"{a.project}_robot", self.container("sim"))
                self.t_net = time.monotonic()
                self.go("net_back", log)
        elif self.phase == "net_back":
            moves = self.moves_after(log, self.t_net)
            if moves:
                c = self.checks["robot network back: mission resumes"]
                c.ok, c.detail = True, f"actions again {now - self.t_net:.0f} s after reconnecting"
                self.say(c.detail)
                self.go("done" if a.cut_only else "slam_wait", log)
            elif now - self.t_phase > a.phase_timeout_s:
                self.fail_phase("robot network back: mission resumes", f"no actions within {a.phase_timeout_s:g} s",
                                log, "done")

    def diagnose(self, log: MissionLog) -> None:
        """After a failed check: what each service last received and sent (from its info), and the
        tail of the logs of the services a resumed mission needs, so that the CI's output alone
        says where the chain broke."""
        now = time.time_ns()
        with log.lock:
            infos = dict(log.infos)
        self.say("diagnosis: age of each service's last message per topic (s), from its last info")
        for name, info in sorted(infos.items()):
            flows = []
            for way in ("inputs", "outputs"):
                for topic, st in (info.stats.get(way) or {}).items():
                    if isinstance(st, dict) and st.get("count"):
                        age = (now - st["last_ns"]) / 1e9 if st.get("last_ns") else float("nan")
                        flows.append(f"{'<' if way == 'inputs' else '>'}{topic} {age:.1f}")
            self.say(f"  {name} (info {(now - info.stamp_ns) / 1e9:.1f} s old): " + ", ".join(flows))
        for service in ("sim", "slam", "planner", "mapper"):
            out = sh(*self.compose, "logs", "--no-color", "--tail", "15", service, check=False, timeout=60)
            for line in (out.stdout or "").splitlines()[-15:]:
                self.say(f"  | {line[:220]}")

    @staticmethod
    def info(log: MissionLog, service: str, what: str):
        with log.lock:
            info = log.infos.get(service)
        if info is None:
            return None
        if service == "mapper":
            return info.stats.get("mapper", {}).get(what)
        return info.stats.get(what)

    def restart_mapper(self, router: BusSettings) -> None:
        """After the mission (a restarted mapper's map starts empty, which would leave the robot
        without the rest of its way): restart the mapper and watch both services' info."""
        from common.bus import ZenohBus
        from common.messages import ServiceInfo
        from common.session import open_session

        log = MissionLog()

        def on_info(key: str, payload: bytes) -> None:
            m = ServiceInfo.decode(payload)
            with log.lock:
                log.infos[m.name] = m
        with open_session(router) as session:
            sub = ZenohBus(session).subscribe(router.keys.info_all, on_info)
            deadline = time.monotonic() + 30
            while self.info(log, "mapper", "epoch") is None and time.monotonic() < deadline:
                time.sleep(0.2)
            self.mapper_epoch = self.info(log, "mapper", "epoch")
            self.say(f"docker compose restart mapper (epoch {self.mapper_epoch})")
            sh(*self.compose, "restart", "mapper")
            self.t_mapper = time.monotonic()
            self.go("mapper_sync", log)
            while self.phase == "mapper_sync":
                self.mapper_sync(log, time.monotonic())
                time.sleep(0.2)
            sub.undeclare()  # type: ignore[attr-defined]

    def mapper_sync(self, log: MissionLog, now: float) -> None:
        c = self.checks["mapper restart: planner resyncs"]
        with log.lock:
            m, p = log.infos.get("mapper"), log.infos.get("planner")
        if m is not None and p is not None and m.stamp_ns > 0:
            me, ms = m.stats.get("mapper", {}).get("epoch"), m.stats.get("mapper", {}).get("seq")
            pe, ps = (p.stats.get("map") or [None, None])[:2]
            # the restarted mapper has fused a few frames since, and the planner follows its deltas
            if me is not None and me != self.mapper_epoch and pe == me and ps is not None and ms is not None \
                    and min(ms, ps) >= self.args.min_seq and abs(ms - ps) <= self.args.max_seq_lag:
                c.ok = True
                c.figures = {"old_epoch": self.mapper_epoch, "epoch": me, "mapper_seq": ms, "planner_seq": ps,
                             "resync_s": round(now - self.t_mapper, 1)}
                c.detail = (f"planner holds the restarted mapper's epoch {me} (old {self.mapper_epoch}) at seq {ps}, "
                            f"mapper at {ms}, {now - self.t_mapper:.0f} s after the restart")
                self.say(c.detail)
                self.go("done", log)
                return
        if now - self.t_phase > self.args.phase_timeout_s:
            pe = (p.stats.get("map") if p is not None else None)
            me = (m.stats.get("mapper", {}).get("epoch"), m.stats.get("mapper", {}).get("seq")) if m is not None else None
            self.fail_phase(c.name, f"planner map {pe}, mapper {me} after {self.args.phase_timeout_s:g} s", log, "done")

    # -- the robot network ------------------------------------------------------------------------
    def start_probe(self) -> None:
        seconds = str(int(self.args.phase_timeout_s + 2 * self.args.hold_s + 30))
        self.probe = subprocess.Popen(["docker", "exec", "-i", "-e", f"PROBE_SECONDS={seconds}", self.container("sim"),
                                       "python", "-"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.probe.stdin.write((ROOT / "deploy" / "ci" / "robot_probe.py").read_text())
        self.probe.stdin.close()  # the script is read; the probe runs for PROBE_SECONDS

        def read() -> None:
            for line in self.probe.stdout:  # type: ignore[union-attr]
                try:
                    self.probe_lines.append({**json.loads(line), "t_recv": time.time()})
                except ValueError:
                    pass
        threading.Thread(target=read, daemon=True).start()

    def cut_network(self) -> None:
        self.t_cut0 = time.time()
        sh("docker", "network", "disconnect", f"{self.args.project}_robot", self.container("sim"))
        self.t_cut1 = time.time()
        self.say(f"robot network cut while moving (docker took {(self.t_cut1 - self.t_cut0) * 1e3:.0f} ms)")

    def cut_time(self, log: MissionLog) -> float:
        """When the link went: ``docker network disconnect`` may take seconds to return on a busy
        host, so the cut is dated by the last robot/state the router still delivered (no later one
        arrives while the robot network is down)."""
        to_wall = time.time() - time.monotonic()
        with log.lock:
            routed = [t + to_wall for t, _ in log.robot if t + to_wall <= self.t_cut1 + self.args.hold_s]
        # robot/tof comes at ~70 Hz (robot/state at 10 Hz): its last routed sample dates the cut to
        # ~15 ms instead of up to 100 ms
        routed += [t for t in list(self.tof_routed) if t <= self.t_cut1 + self.args.hold_s]
        last_routed = max((t for t in routed if t >= self.t_cut0 - 1.0), default=self.t_cut0)
        return max(self.t_cut0, last_routed)

    def judge_cut_by_log(self, log: MissionLog) -> None:
        """A client-mode bridge (the rig's) cannot be probed on its own loopback: the stop is
        dated by its log's halt line ("halt: planner gone ..."), written as it stops the motors
        (the STOP to the Nano follows at once), against the cut."""
        from datetime import datetime

        c = self.checks["robot network cut: motors stop"]
        t_cut = self.cut_time(log)
        out = sh("docker", "logs", "--timestamps", "--since", f"{int(self.t_cut0) - 2}", self.container("sim"),
                 check=False, timeout=60)
        halts = []
        for line in (out.stdout + out.stderr).splitlines():
            m = re.match(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d)(\.\d+)?Z ", line)  # RFC 3339, UTC
            if m and "halt:" in line:
                t = datetime.fromisoformat(m.group(1) + "+00:00").timestamp() + float(m.group(2) or 0)
                if t >= self.t_cut0 - 0.5:
                    halts.append(t)
        c.figures = {"docker_disconnect_ms": round((self.t_cut1 - self.t_cut0) * 1e3), "bridge_mode": "client"}
        if not halts:
            c.ok, c.detail = False, f"the client-mode bridge logged no halt within the {self.args.hold_s:g} s hold"
            return
        stop_ms = (min(halts) - t_cut) * 1e3
        c.figures["stop_ms"] = round(stop_ms)
        c.ok = stop_ms <= self.args.max_stop_ms
        c.detail = (f"client-mode bridge halted the motors {stop_ms:.0f} ms after the link went (limit "
                    f"{self.args.max_stop_ms:g} ms; docker took {(self.t_cut1 - self.t_cut0) * 1e3:.0f} ms to cut it)")
        self.say(c.detail)

    def judge_cut(self, log: MissionLog) -> None:
        """When did the link go, and when did the motors stop (the probe's robot/state)?"""
        if self.args.client_bridge:
            return self.judge_cut_by_log(log)
        c = self.checks["robot network cut: motors stop"]
        samples = [s for s in self.probe_lines if "stamp_ns" in s]
        t_cut = self.cut_time(log)
        c.figures = {"docker_disconnect_ms": round((self.t_cut1 - self.t_cut0) * 1e3),
                     "cut_after_disconnect_began_ms": round((t_cut - self.t_cut0) * 1e3),
                     "probe": [[round(s["stamp_ns"] / 1e9 - self.t_cut0, 3), s["moving"], s["action_id"]]
                               for s in samples if -2 < s["stamp_ns"] / 1e9 - self.t_cut0 < 10]}
        if not samples:
            c.ok, c.detail = False, "the probe inside the bridge container saw no robot/state"
            return
        after = [s for s in samples if s["stamp_ns"] / 1e9 >= t_cut]
        # the stop is the start of the stretch that stays stopped to the end of the hold: an action
        # that ends just after the cut pauses the motors for one sample before the queued one
        # runs (the bridge does not know yet that the link went); that pause is not the stop
        moving = [i for i, s in enumerate(after) if s["moving"]]
        i_stop = moving[-1] + 1 if moving else 0
        if i_stop >= len(after):
            c.ok, c.detail = False, f"still moving {self.args.hold_s:g} s after the cut"
            return
        t_stop = after[i_stop]["stamp_ns"] / 1e9
        pauses = [s for s in after[:i_stop] if not s["moving"]]
        ran_on = sorted({s["action_id"] for s in after[:i_stop] if s["moving"]})
        stop_ms = (t_stop - t_cut) * 1e3
        c.figures.update(stop_ms=round(stop_ms), paused_samples=len(pauses), ran_on_actions=ran_on)
        c.ok = stop_ms <= self.args.max_stop_ms
        c.detail = (f"motors stopped {stop_ms:.0f} ms after the link went (limit {self.args.max_stop_ms:g} ms; "
                    f"docker took {(self.t_cut1 - self.t_cut0) * 1e3:.0f} ms to cut it) and stayed stopped for the "
                    f"{self.args.hold_s:g} s hold" + (f"; before that, action {', '.join(ran_on)} ran on after a pause "
                                                        f"between queued actions" if pauses else ""))
        self.say(c.detail)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--router", required=True, help="the router's published endpoint, e.g. tcp/127.0.0.1:17447")
    p.add_argument("--project", default="stembot", help="compose project name (default stembot)")
    p.add_argument("--secrets", default=str(ROOT / "deploy" / "zenoh" / "secrets"))
    p.add_argument("--plant", default=os.environ.get("SIM_PLANT", "dracaena"))
    p.add_argument("--seed", type=int, default=int(os.environ.get("SIM_SEED", "0")))
    p.add_argument("--climb", type=float, default=float(os.environ.get("SIM_CLIMB", "0.25")))
    p.add_argument("--timeout", type=float, default=900.0, help="mission time limit from the goal (s)")
    p.add_argument("--out", default=str(ROOT / "out" / "ci-docker"))
    p.add_argument("--warmup-steps", type=int, default=3, help="actions before the first fault")
    p.add_argument("--between-steps", type=int, default=2, help="actions between the two mid-mission faults")
    p.add_argument("--min-seq", type=int, default=3, help="deltas of the restarted mapper before comparing")
    p.add_argument("--hold-s", type=float, default=6.0, help="how long each fault is held (s)")
    p.add_argument("--grace-s", type=float, default=1.5, help="an action already in flight may finish (s)")
    p.add_argument("--phase-timeout-s", type=float, default=120.0,
                   help="a fault phase fails when its condition has not come within this long (s)")
    p.add_argument("--max-stop-ms", type=float, default=500.0)
    p.add_argument("--max-seq-lag", type=int, default=10)
    p.add_argument("--no-faults", action="store_true", help="only the mission (it must reach its goal)")
    p.add_argument("--goal-optional", action="store_true",
                   help="with faults: pass on the fault checks alone (the goal is reported, not required)")
    p.add_argument("--cut-only", action="store_true", help="only the robot network cut (and its return)")
    p.add_argument("--client-bridge", action="store_true",
                   help="the bridge is a Zenoh client (the rig's mode): the cut is judged by its log's halt")
    a = p.parse_args()

    password = Path(a.secrets, "operator.password").read_text().strip()  # it sends the goal
    attach = BusSettings(mode="client", connect=[a.router], multicast=False, user="operator", password=password,
                         connect_timeout_s=120)
    faults = Faults(a)
    from common.bus import ZenohBus
    from common.session import open_session

    cfg = MissionConfig(plant=a.plant, seed=a.seed, climb_m=a.climb, timeout_s=a.timeout, out_dir=a.out,
                        startup_timeout_s=600, max_resumes=200, attach=attach)
    t0 = time.monotonic()
    with open_session(attach) as tof_session:
        tof_sub = ZenohBus(tof_session).subscribe(attach.keys.topic("robot/tof"),  # noqa: F841 (kept alive)
                                                  lambda k, p: faults.tof_routed.append(time.time()))
        result = run_mission(cfg, on_running=None if a.no_faults else faults)
    if not a.no_faults and faults.phase not in ("done", "warmup") and not any(c.ok is False for c in faults.checks.values()):
        faults.say(f"the mission ended in phase {faults.phase}")
        faults.diagnose(result.log)
    if faults.probe is not None and faults.probe.poll() is None:
        faults.probe.terminate()
    if not a.no_faults and not a.cut_only:
        faults.check_isolation()  # after the mission: docker exec is slow on a busy host
        faults.restart_mapper(attach)
    checks = [] if a.no_faults else list(faults.checks.values())
    if a.cut_only:
        checks = [c for c in checks if c.name.startswith("robot network")]
    rows = [("mission reaches its goal", result.reached, result.reason, {"steps": result.steps,
             "mission_s": round(result.duration_s, 1), "total_s": round(time.monotonic() - t0, 1)})]
    rows += [(c.name, c.ok, c.detail, c.figures) for c in checks]
    cells = []
    for i, (name, ok, detail, _) in enumerate(rows):
        word = "ok" if ok else ("FAILED" if ok is False else "not reached")
        if i == 0 and a.goal_optional and not ok:
            word = "not required"
        cells.append([name, word, detail])
    print()
    print(table(cells, ["check", "result", "detail"], markdown=True))
    os.makedirs(a.out, exist_ok=True)
    name = "mission.json" if a.no_faults else ("cut-client.json" if a.client_bridge else "faults.json")
    with open(os.path.join(a.out, name), "w") as f:
        json.dump({"rows": [{"check": n, "ok": ok, "detail": d, **fig} for n, ok, d, fig in rows],
                   "events": faults.events + result.events}, f, indent=1)
    required = rows[1:] if (a.goal_optional and not a.no_faults) else rows
    return 0 if all(ok for _, ok, _, _ in required) else 1


if __name__ == "__main__":
    sys.exit(main())
