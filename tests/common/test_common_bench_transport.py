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


@pytest.mark.timeout(120)
def test_bench_transport_stages_split_the_layer_path():
    out = subprocess.run([sys.executable, "-m", "bench.transport", "--json", "--messages", "pose", "frame", "--n", "30",
                          "--warmup", "3", "--duration", "0.1", "--rounds", "1", "--stages"],
                         capture_output=True, text=True, timeout=110)
    assert out.returncode == 0, out.stderr
    rows = [r for r in json.loads(out.stdout) if "total_us" in r]
    assert [r["message"] for r in rows] == ["pose", "frame"]
    for r in rows:
        stages = [r[f"{s}_us"] for s in ("encode", "transit", "hand-off", "decode")]
        assert all(s > 0 for s in stages), r  # every hand-over stamped in order, none skipped
        assert r["total_us"] >= max(stages) and r["put_us"] > 0
        expected = 30 if r["message"] == "pose" else 10
        assert expected - r["lost"] <= r["samples"] <= expected  # a best-effort loss skips its sample
        assert r["bare_ring_us"] > 0 and r["bare_ring_shm_us"] > 0 and r["ratio"] > 0
        assert r["encode_cpu_us"] > 0 and r["decode_cpu_us"] > 0


def test_a_lost_best_effort_message_is_counted_and_skipped_until_too_many(monkeypatch):
    import threading

    from bench import _transport_stages as st

    monkeypatch.setattr(st, "LOST_AFTER_S", 0.01)
    losses = st._Losses("pose bare", 20)  # at most 2 of 20
    done = threading.Event()
    done.set()
    assert losses.arrived(done) and not done.is_set() and losses.count == 0
    assert not losses.arrived(done) and not losses.arrived(done) and losses.count == 2
    with pytest.raises(RuntimeError, match="3 pose bare messages were lost"):
        losses.arrived(done)
