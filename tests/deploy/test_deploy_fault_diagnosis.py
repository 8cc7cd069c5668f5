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
from cli.mission import MissionLog  # noqa: E402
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
