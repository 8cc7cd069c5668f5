"""``stembot up``'s live table (issue 27): infos arrive every 2 s, out of phase with the 1 s refresh,
and every row keeps its pid and rates between them; a row goes STALE only after three publish
periods without an info, DOWN when its liveliness token goes, and is never blanked."""

from __future__ import annotations

import time

import pytest

from app.live_feed import feed_table, undeclare
from cli.live_table import Health, LiveTable, LiveTableConfig
from common.bus import MemoryBus
from common.keys import Keys
from common.messages import ServiceInfo
from common.runtime import Service

pytestmark = pytest.mark.timeout(60)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


# name -> (pid, phase of its 2 s info period, outputs with their rates)
SERVICES = {
    "bridge": (101, 0.15, {"camera/rgbd": 11.8, "robot/state": 20.0}),
    "mapper": (102, 0.95, {"map/delta": 1.59}),
    "planner": (103, 1.35, {"planner/status": 1.0}),
    "slam": (104, 1.75, {"slam/pose": 11.4}),
}


def _info(name: str) -> ServiceInfo:
    pid, _, outs = SERVICES[name]
    return ServiceInfo(name=name, stamp_ns=1, pid=pid, stats={
        "errors": 0, "inputs": {"camera/rgbd": {"rate_hz": 11.0}},
        "outputs": {"info": {"rate_hz": 0.5}, **{k: {"rate_hz": v} for k, v in outs.items()}}})


def _drive(table: LiveTable, clock: FakeClock, t_end: float, silent: set[str], refresh, dt: float = 0.05,
           refresh_s: float = 1.0, period_s: float = 2.0) -> None:
    """Advance the clock to ``t_end`` in small steps: each service not in ``silent`` sends its info
    when its phase comes round, and the screen refreshes every ``refresh_s`` (another phase)."""
    next_info = {n: clock.t + phase for n, (_, phase, _) in SERVICES.items()}
    next_refresh = clock.t + 0.4
    while clock.t < t_end:
        clock.t = round(clock.t + dt, 6)
        for n in SERVICES:
            if clock.t >= next_info[n]:
                next_info[n] += period_s
                if n not in silent:
                    table.on_info(_info(n))
        if clock.t >= next_refresh:
            next_refresh += refresh_s
            refresh()


def _assert_kept(table: LiveTable, name: str) -> None:
    """The row of ``name`` has its pid and its output rates, on the row and in the rendered text."""
    pid, _, outs = SERVICES[name]
    row = next(r for r in table.rows() if r.name == name)
    assert row.pid == pid
    assert row.rates("outputs") == outs  # info itself is not a rate worth showing
    assert row.rates("inputs") == {"camera/rgbd": 11.0}
    line = next(ln for ln in table.render().splitlines() if ln.startswith(name + " "))
    assert str(pid) in line
    for topic, hz in outs.items():
        assert f"{topic} {hz:.1f}" in line


def _health(table: LiveTable) -> dict[str, Health]:
    return {r.name: r.health for r in table.rows()}


def test_rows_keep_pid_and_rates_across_refreshes_out_of_phase():
    clock = FakeClock()
    table = LiveTable(LiveTableConfig(publish_period_s=2.0, stale_periods=3.0), clock=clock, expected=list(SERVICES))
    for n in SERVICES:
        table.on_alive(n, True)
    refreshes: list[dict[str, Health]] = []
    started = clock.t

    def refresh() -> None:
        if clock.t - started < 2.0:  # the first infos are still on their way
            return
        for n in SERVICES:
            _assert_kept(table, n)
        refreshes.append(_health(table))

    _drive(table, clock, clock.t + 30.0, silent=set(), refresh=refresh)
    assert len(refreshes) >= 25
    assert all(h == dict.fromkeys(SERVICES, Health.UP) for h in refreshes)
    ages = [r.age_s for r in table.rows()]
    assert all(a is not None and 0 <= a <= 2.0 for a in ages)  # the age is shown, and it is the info's


def test_a_silent_service_goes_stale_after_three_periods_and_keeps_its_row():
    clock = FakeClock()
    table = LiveTable(LiveTableConfig(publish_period_s=2.0, stale_periods=3.0), clock=clock)
    for n in SERVICES:
        table.on_alive(n, True)
    _drive(table, clock, clock.t + 10.0, silent=set(), refresh=lambda: None)
    last_slam = next(r for r in table.rows() if r.name == "slam").age_s
    assert last_slam is not None
    t_last = clock.t - last_slam  # when slam's last info arrived
    seen: list[tuple[float, Health]] = []

    def refresh() -> None:
        for n in SERVICES:
            _assert_kept(table, n)  # slam's row too: marked, never blanked
        seen.append((clock.t - t_last, _health(table)["slam"]))
        assert all(h is Health.UP for n, h in _health(table).items() if n != "slam")

    _drive(table, clock, clock.t + 12.0, silent={"slam"}, refresh=refresh)
    assert all(h is Health.UP for age, h in seen if age <= 6.0)   # two lost infos are not stale yet
    assert all(h is Health.STALE for age, h in seen if age > 6.0)
    assert any(h is Health.STALE for _, h in seen)
    slam_line = next(ln for ln in table.render().splitlines() if ln.startswith("slam "))
    assert "STALE" in slam_line


def test_a_service_whose_token_went_is_down_with_its_last_info():
    clock = FakeClock()
    table = LiveTable(clock=clock)
    for n in SERVICES:
        table.on_alive(n, True)
    _drive(table, clock, clock.t + 5.0, silent=set(), refresh=lambda: None)
    table.on_alive("mapper", False)
    clock.t += 0.5  # its info is fresh: down all the same
    assert _health(table)["mapper"] is Health.DOWN
    _assert_kept(table, "mapper")
    assert "DOWN" in next(ln for ln in table.render().splitlines() if ln.startswith("mapper "))
    # restarted: the old process's info is shown, marked, until the new one reports
    table.on_alive("mapper", True)
    clock.t += 0.5
    assert _health(table)["mapper"] is Health.STARTING
    table.on_info(_info("mapper"))
    assert _health(table)["mapper"] is Health.UP


def test_expected_services_are_listed_before_they_report():
    table = LiveTable(clock=FakeClock(), expected=["slam", "bridge"])
    rows = table.rows()
    assert [(r.name, r.health, r.pid) for r in rows] == [("bridge", Health.STARTING, None), ("slam", Health.STARTING, None)]
    assert "starting" in table.render()
    assert LiveTable(clock=FakeClock()).render() == "(waiting for services)"


def test_the_feed_keeps_rows_between_infos_over_a_bus():
    """The translator: real services on the in-process bus publish infos; reading the table at any
    moment shows every one with its pid, and a closed service stays listed, DOWN."""
    bus, keys = MemoryBus(), Keys("lt")
    table = LiveTable(LiveTableConfig(publish_period_s=0.3))
    handles = feed_table(bus, keys, table)
    a = Service("alpha", bus, keys, info_period_s=0.3)
    b = Service("beta", bus, keys, info_period_s=0.3)
    try:
        a.start()
        time.sleep(0.13)  # out of phase with alpha
        b.start()
        deadline = time.monotonic() + 10
        while not all(r.pid for r in table.rows()) or len(table.rows()) < 2:
            assert time.monotonic() < deadline, table.render()
            time.sleep(0.02)
        for _ in range(15):  # refreshes at 0.07 s: most of them fall between two infos
            time.sleep(0.07)
            assert {r.name: r.health for r in table.rows()} == {"alpha": Health.UP, "beta": Health.UP}
            assert all(r.pid for r in table.rows())
        b.close()
        deadline = time.monotonic() + 10
        while {r.name: r.health for r in table.rows()}.get("beta") is not Health.DOWN:
            assert time.monotonic() < deadline, table.render()
            time.sleep(0.02)
        beta = next(r for r in table.rows() if r.name == "beta")
        assert beta.pid and "DOWN" in table.render()
    finally:
        undeclare(handles)
        a.close()
        b.close()
