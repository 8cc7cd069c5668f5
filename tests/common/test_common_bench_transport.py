"""The transport benchmark runs and reports every path with sane numbers (a smoke test, not a timing)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.timeout(120)
def test_bench_transport_json_rows():
    out = subprocess.run([sys.executable, "-m", "bench.transport", "--json", "--messages", "pose", "--n", "30",
                          "--warmup", "3", "--duration", "0.2", "--rounds", "1"],
                         capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    paths = {r["path"] for r in rows if "p50_us" in r}
    assert paths == {"zenoh/stream/callback", "zenoh/stream/ring", "layer/latest",
                     "zenoh/command/callback", "zenoh/command/fifo", "layer/ordered"}
    vs = {r["path"]: r["vs"] for r in rows if "p50_us" in r}
    assert vs["layer/latest"] == "zenoh/stream/ring" and vs["layer/ordered"] == "zenoh/command/fifo"  # like for like
    assert vs["zenoh/stream/ring"] == "zenoh/stream/callback" and vs["zenoh/command/fifo"] == "zenoh/command/callback"
    for r in rows:
        assert all(not isinstance(v, (dict, list)) for v in r.values()), "rows must be flat"
        assert r["malloc"] in ("tuned", "default")
        if "p50_us" in r:
            assert r["lost"] == 0 and r["samples"] == 30 and 0 < r["p50_us"] <= r["p99_us"]
            assert r["recv_per_s"] > 0
            if r["vs"]:
                assert r["ratio_p50"] > 0 and r["ratio_p99"] > 0
    assert any(r["path"] == "codec only" and r["decode_us"] > 0 for r in rows)
