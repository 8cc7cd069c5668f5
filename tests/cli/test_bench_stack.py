"""bench/stack.py: the live stack's report has every service with finite figures, and its
arithmetic (one info pair per process, CPU from /proc) is what it says."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.stack import (SERVICES, InfoSample, Observer, StackBenchConfig, add_projection, cpu_seconds, latency_rows,
                         render, run, service_row, target_rates)

ROOT = Path(__file__).resolve().parents[2]


def _info(t: float, pid: int, cpu: float, frames_in: int, dropped: int, frames_out: int) -> InfoSample:
    stats = {"inputs": {"camera/rgbd": {"count": frames_in, "dropped": dropped}},
             "outputs": {"slam/pose": {"count": frames_out}}}
    return InfoSample(t=t, stamp_ns=int(t * 1e9), pid=pid, stats=stats, cpu_s=cpu)


def test_a_service_row_divides_the_window_s_cpu_and_counts():
    samples = [_info(0.5, 7, 1.0, 0, 0, 0),         # before the window: ignored
               _info(1.0, 7, 2.0, 10, 2, 10),
               _info(3.0, 7, 3.0, 50, 12, 50),
               _info(9.0, 7, 9.0, 99, 99, 99)]       # after it: ignored
    row = service_row("slam", samples, (1.0, 4.0), cores=2)
    assert row["interval_s"] == pytest.approx(2.0)
    assert row["cores"] == pytest.approx(0.5) and row["share_%"] == pytest.approx(25.0)
    assert row["out_hz"] == pytest.approx(20.0)
    assert row["in_hz"] == pytest.approx(25.0)      # taken (40) + overwritten (10) over 2 s
    assert row["dropped"] == 10
    assert row["cpu_ms_per_frame"] == pytest.approx(25.0)  # 1 s of CPU over 40 poses


def test_a_restarted_process_or_a_single_info_gives_no_figures():
    one = [_info(1.0, 7, 2.0, 10, 0, 10)]
    restarted = [_info(1.0, 7, 2.0, 10, 0, 10), _info(3.0, 8, 0.1, 2, 0, 2)]
    for samples in (one, restarted):
        row = service_row("slam", samples, (0.0, 5.0), cores=2)
        assert math.isnan(row["cores"]) and math.isnan(row["out_hz"])


def test_cpu_time_of_a_process_grows_with_its_work_and_is_none_when_it_is_gone():
    before = cpu_seconds(os.getpid())
    x = 0
    for i in range(3_000_000):
        x += i * i
    assert cpu_seconds(os.getpid()) > before
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert cpu_seconds(p.pid) is None


def test_the_projection_scales_cpu_per_frame_to_each_stage_s_target_rate():
    cfg = StackBenchConfig(camera_hz=30.0, label_target_hz=15.0)
    rows = [{"service": "slam", "cpu_ms_per_frame": 20.0}, {"service": "segmenter", "cpu_ms_per_frame": 300.0},
            {"service": "router", "cpu_ms_per_frame": float("nan")}]
    add_projection(rows, target_rates(cfg))
    assert rows[0]["cores_at_target"] == pytest.approx(0.6)   # 20 ms x 30 Hz
    assert rows[1]["cores_at_target"] == pytest.approx(4.5)   # 300 ms x 15 Hz
    assert math.isnan(rows[2]["cores_at_target"])


def test_latencies_are_percentiles_of_what_arrived_and_nan_without_any():
    obs = Observer()
    obs.pose_ms = [10.0, 20.0, 30.0, 40.0, 50.0]
    rows = {r["path"]: r for r in latency_rows(obs)}
    assert rows["capture -> pose"]["p50_ms"] == pytest.approx(30.0) and rows["capture -> pose"]["n"] == 5
    assert math.isnan(rows["capture -> map"]["p50_ms"]) and rows["capture -> map"]["n"] == 0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_live_stack_at_a_low_rate_reports_every_service_with_finite_figures(tmp_path):
    report = run(StackBenchConfig(camera_hz=4.0, seconds=7.0, warmup_s=1.0, out_dir=str(tmp_path)))
    rows = {r["service"]: r for r in report["services"]}
    assert set(SERVICES) | {"router", "bench"} <= set(rows)
    assert not report["exited"]
    for name in SERVICES:
        r = rows[name]
        assert all(math.isfinite(r[k]) for k in ("cores", "share_%", "out_hz", "interval_s")), r
        assert r["cores"] > 0, r
    for name in ("bridge", "slam", "segmenter", "mapper"):
        assert math.isfinite(rows[name]["cpu_ms_per_frame"]) and rows[name]["cpu_ms_per_frame"] > 0, rows[name]
    for name in ("slam", "segmenter", "mapper"):
        assert math.isfinite(rows[name]["in_hz"]) and rows[name]["dropped"] >= 0, rows[name]
    for lat in report["latency"]:
        assert lat["n"] > 0 and 0 < lat["p50_ms"] <= lat["p95_ms"] < 60_000, lat
    assert report["coverage"]["frames_posed"] > 0
    assert all(math.isfinite(rows[n]["cores_at_target"]) for n in ("bridge", "slam", "segmenter", "mapper"))
    text = render(report)
    assert all(name in text for name in (*SERVICES, "capture -> pose", "capture -> labels", "capture -> map"))


def test_the_command_refuses_bad_arguments_and_its_json_holds_no_nan():
    p = subprocess.run([sys.executable, "-m", "bench.stack", "--seconds", "0"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--seconds" in p.stderr
    # the JSON form of a report: NaN becomes null, so any JSON reader takes it
    from bench.stack import _json_safe
    assert json.loads(json.dumps(_json_safe({"a": [float("nan"), 1.0]}))) == {"a": [None, 1.0]}
