"""The live-mission retry helper: one retry, and a failed attempt says why in the test output."""

from __future__ import annotations

from dataclasses import dataclass

from mission_attempts import first_success


@dataclass
class Outcome:
    reached: bool
    reason: str
    out_dir: str


def test_a_failed_attempt_is_retried_once_and_prints_its_service_logs(tmp_path, capsys):
    logs = tmp_path / "attempt0" / "logs"
    logs.mkdir(parents=True)
    (logs / "slam.log").write_text("".join(f"line {i}\n" for i in range(30)) + "tracking lost at frame 148\n")
    outcomes = [Outcome(False, "stopped: tracking lost", str(tmp_path / "attempt0")),
                Outcome(True, "reached", str(tmp_path / "attempt1"))]
    result, failed = first_success(lambda i: outcomes[i], lambda r: r.reached, lambda r: r.reason)
    assert result.reached and failed == ["stopped: tracking lost"]
    out = capsys.readouterr().out
    assert "attempt 1 failed: stopped: tracking lost" in out
    assert "tracking lost at frame 148" in out and "line 29" in out and "line 5\n" not in out


def test_both_attempts_failing_names_both_reasons():
    outcomes = [Outcome(False, "timeout", "/nonexistent/a0"), Outcome(False, "stopped", "/nonexistent/a1")]
    result, failed = first_success(lambda i: outcomes[i], lambda r: r.reached, lambda r: r.reason)
    assert not result.reached and failed == ["timeout", "stopped"]
