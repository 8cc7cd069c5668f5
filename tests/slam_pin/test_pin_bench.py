"""``bench.slam --pin-seeds``: one pin row per seed and their mean, and a clear error on a bad seed."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from bench import slam as bench_slam  # noqa: E402


def test_pin_seeds_give_one_row_each_and_their_mean():
    rows = bench_slam.bench(["sim:dracaena"], 4, 1, None, ["fast", "pin"], pin_seeds=[0, 1])
    by = {r["method"]: r for r in rows}
    assert {"fast", "pin:s0", "pin:s1", "pin:mean2"} <= set(by)
    mean = (by["pin:s0"]["ate_mm"] + by["pin:s1"]["ate_mm"]) / 2
    assert by["pin:mean2"]["ate_mm"] == pytest.approx(mean, abs=1e-3)
    assert by["pin:mean2"]["ate_vs_fast"] == pytest.approx(by["pin:mean2"]["ate_mm"] / by["fast"]["ate_mm"], abs=0.01)


def test_a_bad_seed_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        bench_slam.main(["--pin-seeds", "zero"])
    assert exc.value.code == 2
    assert "--pin-seeds" in capsys.readouterr().err
