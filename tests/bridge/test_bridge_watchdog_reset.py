"""The bridge on the host-built firmware with its hardware watchdog on (``--hw-watchdog``): a hung
firmware is reset by the watchdog, the bridge reconnects through the same link and says why the
Nano rebooted (a warning and ``watchdog_resets`` in its stats; robot/state's ``fault`` says it for
2 s, unless a newer Nano fault replaces it)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from services.bridge.core import BridgeCore

from bridge_recorder import Recorder, bridge_config


def test_a_watchdog_reset_of_the_nano_is_reported(native_binary, tmp_path, caplog, zh):
    link = str(tmp_path / "nano")
    proc = subprocess.Popen([str(native_binary), "--link", link, "--hw-watchdog"], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, bufsize=0)
    core = None
    try:
        zh.wait_for(lambda: Path(link).exists(), 10, what="the host firmware's link")
        proc.stdin.write(b"T 200 0\n")  # a valid ToF reading (the plant's input), so no ToF fault
        rec = Recorder()
        core = BridgeCore(bridge_config(link), rec.outputs()).start()
        assert core.wait_ready(5.0), "bridge did not reach the Nano"
        assert core.stats.watchdog_resets == 0  # a power-on boot
        proc.stdin.write(b"H 3000\n")  # the firmware's main loop hangs: the watchdog resets it
        zh.wait_for(lambda: core.stats.watchdog_resets == 1, 15, what="a watchdog reset seen by the bridge")
        proc.stdin.write(b"T 200 0\n")
        assert "hardware watchdog reset it" in caplog.text
    finally:
        if core is not None:
            core.close()
        proc.kill()
        proc.wait(5)
