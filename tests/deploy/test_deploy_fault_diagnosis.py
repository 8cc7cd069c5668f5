"""The container CI's diagnosis after a failed fault phase (deploy/ci/mission_faults.py): the CI
keeps only the output, so it must say, per service, how long ago each input last arrived and
each output last left, and show the services' last log lines; with no engine it still prints."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "deploy" / "ci"))

import mission_faults  # noqa: E402
from app.mission import MissionLog  # noqa: E402
from common.messages import ServiceInfo  # noqa: E402


def test_the_diagnosis_names_each_services_stale_inputs_and_outputs(monkeypatch, capsys):
    calls = []

    def fake_sh(*cmd, **kw):
        calls.append(cmd)
        return mission_faults.subprocess.CompletedProcess(cmd, 0, stdout="slam-1 | tracking ok at frame 12\n", stderr="")
    monkeypatch.setattr(mission_faults, "sh", fake_sh)
    faults = mission_faults.Faults(argparse.Namespace(project="stembot-test"))
    now = time.time_ns()
    log = MissionLog()
    log.infos["slam"] = ServiceInfo(name="slam", stamp_ns=now - 1_000_000_000, stats={
        "inputs": {"camera/rgbd": {"count": 40, "last_ns": now - 35_000_000_000}, "robot/state": {"count": 0}},
        "outputs": {"slam/pose": {"count": 40, "last_ns": now - 35_000_000_000}}})
    faults.diagnose(log)
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "slam (info" in x)
    assert "<camera/rgbd 35." in line and ">slam/pose 35." in line
    assert "robot/state" not in line  # nothing ever came: no age to give
    assert "tracking ok at frame 12" in out
    assert [c[-1] for c in calls] == ["sim", "slam", "planner", "mapper"]


# robot/state inside the bridge's container around a cut in the CI (36e391d+, s after the start of
# `docker network disconnect`; the link went at 0.355 s): action 9 ended just after the cut, the
# motors paused for one sample, the queued action 10 ran 200 ms, then the halt stopped them
CI_PROBE = [(-0.149, True, "a-8"), (-0.044, True, "a-9"), (0.052, True, "a-9"), (0.219, True, "a-9"),
            (0.271, True, "a-9"), (0.372, False, "a-10"), (0.473, True, "a-10"), (0.574, True, "a-10")] + \
           [(0.676 + 0.1 * k, False, "") for k in range(58)]


def _judge(probe, link_went_s=0.355):
    faults = mission_faults.Faults(argparse.Namespace(project="stembot-test", hold_s=6.0, max_stop_ms=500.0, client_bridge=False))
    t0 = time.time() - 10.0
    faults.t_cut0, faults.t_cut1 = t0, t0 + 0.416
    faults.tof_routed = [t0 + link_went_s]
    faults.probe_lines = [{"stamp_ns": int((t0 + t) * 1e9), "moving": m, "action_id": a} for t, m, a in probe]
    faults.judge_cut(MissionLog())
    return faults.checks["robot network cut: motors stop"]


def test_a_pause_between_queued_actions_is_not_the_stop():
    c = _judge(CI_PROBE)
    assert c.ok, c.detail
    assert c.figures["stop_ms"] == round((0.676 - 0.355) * 1e3)  # the halt, not the pause at 0.372
    assert c.figures["ran_on_actions"] == ["a-10"] and "ran on" in c.detail


def test_motion_later_than_the_limit_or_at_the_end_of_the_hold_fails():
    late = [(t, m or 0.9 < t < 1.0, a) for t, m, a in CI_PROBE]  # moves again 0.5 s after the stop
    c = _judge(late)
    assert not c.ok and c.figures["stop_ms"] > 500, c.detail
    c = _judge(CI_PROBE[:-1] + [(6.5, True, "a-11")])
    assert not c.ok and "still moving" in c.detail


def _judge_client(log_lines: list[str], link_went_s=0.355):
    """The client-mode bridge's cut, judged from its container log (docker logs --timestamps)."""
    faults = mission_faults.Faults(argparse.Namespace(project="stembot-test", hold_s=6.0, max_stop_ms=500.0,
                                                      client_bridge=True))
    t0 = time.time() - 10.0
    faults.t_cut0, faults.t_cut1 = t0, t0 + 0.416
    faults.tof_routed = [t0 + link_went_s]

    def stamp(s: float) -> str:
        return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0 + s)) + f"{(t0 + s) % 1:.9f}"[1:] + "Z"

    text = "\n".join(f"{stamp(s)} {line}" for s, line in log_lines)
    faults.container = lambda service: "sim-1"
    mission_faults.sh = lambda *cmd, **kw: mission_faults.subprocess.CompletedProcess(cmd, 0, stdout=text, stderr="")
    faults.judge_cut(MissionLog())
    return faults.checks["robot network cut: motors stop"]


def test_a_client_mode_bridge_is_judged_by_its_halt_line(monkeypatch):
    monkeypatch.setattr(mission_faults, "sh", mission_faults.sh)  # restored after the test
    c = _judge_client([(-1.0, "I bridge: started"), (0.63, "W bridge.core: halt: planner gone (1 queued action(s) dropped)")])
    assert c.ok and c.figures["stop_ms"] == round((0.63 - 0.355) * 1e3), c.detail
    c = _judge_client([(0.95, "W bridge.core: halt: planner gone")])
    assert not c.ok and c.figures["stop_ms"] > 500
    c = _judge_client([(0.2, "I bridge: nothing")])
    assert not c.ok and "no halt" in c.detail
