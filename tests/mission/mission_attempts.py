"""One retry for a live mission: why, and how.

A live mission is real time on two cores: the simulator renders, SLAM, the segmenter, the mapper
and the planner share them, and a burst of load (the CI machine's other jobs, the OS) can make a
good stack miss its goal in one run, which a second run on the same stack then reaches. A
broken stack misses it both times, so a test that allows one retry still fails on every real
regression; the failed attempts' reasons are printed and named in the assertion message, so a
flaky run is visible in the log instead of hidden. Each failed attempt also prints the last lines
of its services' logs (the CI keeps only the test output: this is what says why).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, TypeVar

R = TypeVar("R")
ATTEMPTS = 2
LOG_TAIL_LINES = 12
LOGGED_SERVICES = ("slam", "planner", "mapper", "bridge")


def print_log_tails(result: object, lines: int = LOG_TAIL_LINES) -> None:
    """The last ``lines`` lines of each service log of a mission result (``out_dir/logs``; a
    tuple's first item for tests that return more), long lines cut."""
    first = result[0] if isinstance(result, tuple) and result else result
    out_dir = getattr(first, "out_dir", None)
    if not out_dir:
        return
    for name in LOGGED_SERVICES:
        path = Path(out_dir) / "logs" / f"{name}.log"
        if path.is_file():
            tail = path.read_text(errors="replace").splitlines()[-lines:]
            print(f"--- {path} (last {len(tail)} lines)")
            for line in tail:
                print("  " + line[:240])


def first_success(run: Callable[[int], R], succeeded: Callable[[R], bool], describe: Callable[[R], str],
                  attempts: int = ATTEMPTS) -> tuple[R, list[str]]:
    """``run(i)`` for i = 0, 1, ... until ``succeeded``; returns the last result and the reasons
    of the attempts that failed (empty when the first one succeeded)."""
    failures: list[str] = []
    result = run(0)
    for i in range(1, attempts):
        if succeeded(result):
            break
        failures.append(describe(result))
        print(f"live mission attempt {i} failed: {failures[-1]}; retrying once")
        print_log_tails(result)
        result = run(i)
    if not succeeded(result):
        failures.append(describe(result))
        print(f"live mission attempt {attempts} failed: {failures[-1]}")
        print_log_tails(result)
    return result, failures
