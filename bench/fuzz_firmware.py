"""Fuzzing of the firmware's serial parser and command dispatch at length (libFuzzer, ASan, UBSan).

Builds ``firmware/build/fuzz/fuzz_serial`` (``make -C firmware fuzz``: clang++
``-fsanitize=fuzzer,address,undefined``, the harness is ``firmware/fuzz/fuzz_serial.cpp``), writes
a seed corpus of valid protocol traffic made with the host's codec (``services/bridge/protocol.py``),
runs the fuzzer and prints one row per run: executions per second, coverage (libFuzzer's edges
``cov`` and features ``ft``; with ``--source-coverage`` also the line and branch coverage of
``firmware/src`` by the corpus), corpus size and the crashes found (sanitizer reports and broken invariants, with the inputs saved
under ``firmware/build/fuzz/artifacts``). The corpus persists in ``firmware/build/fuzz/corpus``, so
later runs go on from where the last one stopped. CI runs a 20 s version
(``tests/firmware/test_firmware_fuzz.py``).

    python -m bench.fuzz_firmware                   # 10 minutes, one process
    python -m bench.fuzz_firmware --seconds 3600    # an hour
    python -m bench.fuzz_firmware --workers 2       # libFuzzer fork mode: keeps going after a crash
    python -m bench.fuzz_firmware --json            # rows as JSON
    python -m bench.fuzz_firmware --source-coverage # plus line/branch coverage of firmware/src (llvm-cov)
    python -m bench.fuzz_firmware --fresh           # drop the saved corpus first

A crash input reproduces with ``firmware/build/fuzz/fuzz_serial <file>``; once its bug is fixed,
copy it to ``firmware/fuzz/regressions/`` (every test run executes that folder).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

from cli.format import table

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
FUZZ_DIR = FIRMWARE / "build" / "fuzz"
BINARY = FUZZ_DIR / "fuzz_serial"
REGRESSIONS = FIRMWARE / "fuzz" / "regressions"
CRASH_MARKERS = ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error:", "invariant failed",
                 "deadly signal", "ERROR: libFuzzer")


class FuzzUnavailable(RuntimeError):
    """clang++ with libFuzzer and the sanitizer runtimes is not installed or cannot link."""


def build() -> Path:
    """``make -C firmware fuzz``; the harness binary, or ``FuzzUnavailable`` saying what is missing."""
    cxx = os.environ.get("FUZZ_CXX", "clang++")
    if shutil.which(cxx) is None:
        raise FuzzUnavailable(f"{cxx} not found (Debian: apt-get install clang libclang-rt-dev)")
    try:
        r = subprocess.run(["make", "-C", str(FIRMWARE), "fuzz", f"FUZZ_CXX={cxx}"], capture_output=True,
                           text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise FuzzUnavailable(f"cannot run make: {exc}") from None
    if r.returncode != 0:
        out = r.stdout + r.stderr
        if "libclang_rt" in out or "fsanitize" in out or "fuzzer" in out.lower():
            raise FuzzUnavailable("clang++ cannot link -fsanitize=fuzzer,address,undefined (Debian: apt-get "
                                  f"install libclang-rt-dev):\n{out[-2000:]}")
        raise RuntimeError(f"make -C firmware fuzz failed:\n{out}")  # a real build error: not a skip
    return BINARY


# ----------------------------------------------------------------------------- seed corpus

def _config(chunk: int = 64, step_ms: int = 1, mode: str = "raw") -> bytes:
    """The harness's first byte: bytes per pass, stream mode (raw, framed, packet), ms per pass."""
    chunks = (1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 24, 32, 40, 48, 56, 64)
    steps = {1: 0, 5: 1, 12: 2, 300: 3}
    modes = {"raw": 0, "packet": 16, "framed": 32}
    return bytes([chunks.index(chunk) | modes[mode] | (steps[step_ms] << 6)])


def _session_traffic() -> list[list]:
    from services.bridge import protocol as P

    hello = P.Hello(session=0x1234)
    hb = P.Heartbeat(host_ms=5)
    up = P.ActionCmd(id=1, primitive=P.Primitive.UP, effort=600, duration_ms=300)
    return [
        [hello, hb],
        [hello, up, hb, P.QueryAction(id=1), hb, P.Stop()],
        [hello] + [P.ActionCmd(id=i + 1, primitive=i % 7, effort=100 * i, duration_ms=50 * i) for i in range(8)],
        [hello, P.ActionCmd(id=9, primitive=P.Primitive.PITCH_OUT, effort=1000, duration_ms=5000), P.EStop(engage=1),
         up, P.EStop(engage=0), up],
        [hello, P.SetParams(kp=20.0, ki=0.1, kd=5.0, setpoint_mm=16.0, flags=1), hb,
         P.SetParams(kp=1e4 - 1, ki=0.0, kd=9999.0, setpoint_mm=254.9, flags=0)],
        [hello, up, up, P.ActionCmd(id=2, primitive=P.Primitive.LEFT, effort=1000, duration_ms=0)],
        [P.Hello(session=1), up, P.Hello(session=2), up, P.Hello(session=2), up],
    ]


def seed_inputs() -> dict[str, bytes]:
    """Named fuzz inputs: valid protocol traffic (raw and framed), and the parser's edge cases."""
    from services.bridge import protocol as P

    seeds: dict[str, bytes] = {}
    for i, msgs in enumerate(_session_traffic()):
        stream = b"".join(P.encode(m, seq) for seq, m in enumerate(msgs))
        for chunk, step in ((64, 1), (7, 5), (64, 12), (1, 300)):
            seeds[f"session{i}_c{chunk}_t{step}"] = _config(chunk, step) + stream
        records = b"".join(bytes([m.TYPE, 0]) + m.pack_body() for m in msgs)
        seeds[f"session{i}_framed"] = _config(64, 1, "framed") + records
        packets = b"".join(bytes([3 + len(m.pack_body()), m.TYPE, seq, len(m.pack_body())]) + m.pack_body()
                           for seq, m in enumerate(msgs))
        seeds[f"session{i}_packet"] = _config(64, 1, "packet") + packets
    good = P.encode(P.Heartbeat(host_ms=1), 9)
    seeds["garbage_then_frame"] = _config() + b"\x11\x22\x00\x33" + good
    seeds["cut_frame"] = _config() + good[:-3] + good
    seeds["long_run"] = _config() + b"\x55" * 200 + good
    seeds["max_body"] = _config() + P.encode_packet(0x3E, 1, bytes(range(1, 41)))
    seeds["unknown_type"] = _config() + P.encode_packet(0x40, 2, b"") + P.encode_packet(0xFF, 3, b"\x01")
    seeds["wrong_size"] = _config() + P.encode_packet(P.ActionCmd.TYPE, 4, b"\x01\x00\x00\x00\x01")
    seeds["nan_params"] = _config() + P.encode_packet(P.SetParams.TYPE, 5, struct.pack("<ffffB", float("nan"), 0.1,
                                                                                              5.0, 16.0, 1))
    seeds["framed_any_size"] = _config(mode="framed") + bytes([P.ActionCmd.TYPE, 0x80 | 40]) + bytes(40)
    seeds["packet_lying_length"] = _config(mode="packet") + bytes([12, P.ActionCmd.TYPE, 1, 40]) + bytes(9)
    seeds["delimiters"] = _config(2) + b"\x00" * 64
    return seeds


def write_seeds(directory: Path) -> int:
    directory.mkdir(parents=True, exist_ok=True)
    seeds = seed_inputs()
    for name, data in seeds.items():
        (directory / name).write_bytes(data)
    return len(seeds)


# ----------------------------------------------------------------------------- running

_STATUS = re.compile(r"#(\d+)\s*:?\s+\w*\s*cov: (\d+) ft: (\d+) corp: (\d+)")
_EXECS = re.compile(r"exec/s: (\d+)")
_FORK_CRASH = re.compile(r"oom/timeout/crash: (\d+)/(\d+)/(\d+)")


def parse_output(text: str) -> dict:
    """The last status line of libFuzzer's log (one process or fork mode) as numbers."""
    row = {"execs": 0, "exec_per_s": 0, "cov": 0, "ft": 0, "corpus": 0}
    for line in text.splitlines():
        m = _STATUS.search(line)
        if not m:
            continue
        row.update(execs=int(m.group(1)), cov=int(m.group(2)), ft=int(m.group(3)), corpus=int(m.group(4)))
        e = _EXECS.search(line)
        if e:
            row["exec_per_s"] = int(e.group(1))
        f = _FORK_CRASH.search(line)
        if f:
            row["fork_oom_timeout_crash"] = tuple(int(x) for x in f.groups())
    m = re.search(r"Done (\d+) runs in (\d+) second", text)
    if m:
        row["execs"] = int(m.group(1))
        if int(m.group(2)):
            row["exec_per_s"] = int(m.group(1)) // int(m.group(2))
    return row


def run(seconds: float, *, runs: int | None = None, workers: int = 0, corpus: Path | None = None,
        artifacts: Path | None = None, fresh: bool = False, binary: Path = BINARY) -> dict:
    """One fuzzing run; a row with its numbers, the crash inputs and the sanitizer's first report."""
    corpus = corpus or FUZZ_DIR / "corpus"
    artifacts = artifacts or FUZZ_DIR / "artifacts"
    seeds = corpus.parent / (corpus.name + "-seeds")
    if fresh and corpus.exists():
        shutil.rmtree(corpus)
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    n_seeds = write_seeds(seeds)
    before = set(artifacts.iterdir())
    args = [str(binary), f"-max_total_time={max(1, int(seconds))}", "-timeout=10", "-rss_limit_mb=2048",
            "-max_len=512", "-print_final_stats=1", f"-artifact_prefix={artifacts}/"]
    if runs is not None:
        args.append(f"-runs={runs}")
    if workers > 0:
        args += [f"-fork={workers}", "-ignore_crashes=1", "-ignore_timeouts=1", "-ignore_ooms=1"]
    dirs = [str(corpus), str(seeds)]
    if REGRESSIONS.is_dir() and any(REGRESSIONS.iterdir()):
        dirs.append(str(REGRESSIONS))  # read, never written: libFuzzer adds new inputs to the first
    t0 = time.monotonic()
    r = subprocess.run(args + dirs, capture_output=True, text=True, timeout=seconds + 120,
                       env={**os.environ, "ASAN_OPTIONS": "abort_on_error=0:detect_leaks=1",
                            "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"})
    wall = time.monotonic() - t0
    log = r.stdout + r.stderr
    row = parse_output(log)
    new = sorted(p for p in set(artifacts.iterdir()) - before if p.is_file())
    crash_files = [p for p in new if p.name.startswith(("crash-", "leak-", "timeout-", "oom-"))]
    report = ""
    for marker in CRASH_MARKERS:
        i = log.find(marker)
        if i >= 0:
            start = log.rfind("\n", 0, max(0, i - 200)) + 1
            report = log[start:start + 3000]
            break
    row.update(seconds=round(wall, 1), workers=workers or 1, seeds=n_seeds, returncode=r.returncode,
               crashes=len(crash_files), crash_files=[str(p) for p in crash_files], report=report)
    if not row["exec_per_s"] and row["execs"] and wall > 0:
        row["exec_per_s"] = int(row["execs"] / wall)
    row["ok"] = r.returncode == 0 and not crash_files and not report
    row["log_tail"] = log[-4000:]
    return row


def source_coverage(corpus_dirs: list[Path]) -> dict:
    """Line and branch coverage of firmware/src/*.cpp by the corpus (llvm-cov on the fuzz-cov build)."""
    cxx = os.environ.get("FUZZ_CXX", "clang++")
    r = subprocess.run(["make", "-C", str(FIRMWARE), "fuzz-cov", f"FUZZ_CXX={cxx}"], capture_output=True, text=True,
                       timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"make fuzz-cov failed:\n{r.stdout}{r.stderr}")
    tools = [shutil.which(t) for t in ("llvm-profdata", "llvm-cov")]
    if None in tools:
        raise FuzzUnavailable("llvm-profdata / llvm-cov not found (Debian: apt-get install llvm)")
    binary = FUZZ_DIR / "fuzz_serial_cov"
    raw, data = FUZZ_DIR / "cov.profraw", FUZZ_DIR / "cov.profdata"
    subprocess.run([str(binary), "-runs=0", *map(str, corpus_dirs)], capture_output=True, timeout=600,
                   env={**os.environ, "LLVM_PROFILE_FILE": str(raw)}, check=True)
    subprocess.run([tools[0], "merge", "-o", str(data), str(raw)], check=True, capture_output=True)
    srcs = sorted(str(p) for p in (FIRMWARE / "src").glob("*.cpp"))
    rep = subprocess.run([tools[1], "report", str(binary), f"-instr-profile={data}", *srcs], capture_output=True,
                         text=True, check=True).stdout
    total = next(ln for ln in rep.splitlines() if ln.startswith("TOTAL")).split()
    # TOTAL regions missed cover functions missed executed lines missed cover branches missed cover
    return {"line_cov": total[9], "branch_cov": total[12] if len(total) > 12 else ""}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600, help="fuzzing time (default 600)")
    ap.add_argument("--runs", type=int, default=None, help="stop after this many inputs instead")
    ap.add_argument("--workers", type=int, default=0, help="libFuzzer -fork=N: N processes, keep going after crashes")
    ap.add_argument("--fresh", action="store_true", help="start from the seeds alone (drop the saved corpus)")
    ap.add_argument("--source-coverage", action="store_true",
                    help="also report line/branch coverage of firmware/src by the corpus (llvm-cov)")
    ap.add_argument("--json", action="store_true", help="print the row as JSON")
    a = ap.parse_args(argv)
    try:
        build()
    except FuzzUnavailable as exc:
        print(f"fuzzing unavailable: {exc}", file=sys.stderr)
        return 2
    row = run(a.seconds, runs=a.runs, workers=a.workers, fresh=a.fresh)
    if a.source_coverage:
        row.update(source_coverage([FUZZ_DIR / "corpus", FUZZ_DIR / "corpus-seeds", REGRESSIONS]))
    if a.json:
        print(json.dumps({k: v for k, v in row.items() if k != "log_tail"}, indent=1))
    else:
        cols = ["seconds", "workers", "execs", "exec_per_s", "cov", "ft", "corpus", "crashes"]
        print(table([row], cols + (["line_cov", "branch_cov"] if "line_cov" in row else []), markdown=True))
        for f in row["crash_files"]:
            print(f"crash input: {f}   (reproduce: {BINARY} {f})")
        if row["report"]:
            print("\nfirst report:\n" + row["report"])
        elif not row["ok"]:
            print("\nlibFuzzer log tail:\n" + row["log_tail"])
    return 0 if row["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
