"""`make test`: every test of the suite, in three pytest sessions, two of them side by side.

1. Side by side: the `cpu` tests (tests/conftest.py CPU_MODULES: in-process flights,
   parsers, file loaders) at the lowest priority (nice 19), and in this terminal the
   rest but the `realtime` ones: the lockstep flights (fw-sim --lockstep, whose figures
   do not depend on the host) and the other subprocess tests, MAIN_WORKERS modules at
   a time.
2. Then the `realtime` tests (tests/conftest.py REALTIME_MODULES and the real-time
   latency flight), with none of the others: their subject is the wall clock, and a
   CPU-bound neighbour slows a flight's steps whatever its priority (measured: two
   nice-19 or SCHED_IDLE busy loops double the median latency of a speed-up-5 flight and
   triple its p99). They run REALTIME_WORKERS at a time, the pty and TIMESYNC modules
   one after the other on one worker (tests/conftest.py UART_MODULES).

The cpu session's output is kept in a file and printed when it ends; each session's
wall time is printed, then the count over all three (from their JUnit files), and the
exit code is the first non-zero one. Extra arguments go
to every session.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

BASE = ["-m", "pytest", "-q", "-p", "no:cacheprovider", "--durations=15"]
EXCLUDED = "not e2e and not soak"
MAIN_WORKERS = 2
"""Modules the main session runs at once (pytest-xdist, a module per worker): its tests
mostly wait on subprocesses paced by the wall clock or in lockstep, and use under half a
core on average on a normal hour. Three side by side passed on normal hours, but on a
slow hour of this host (the same work taking 1.7x the CPU time) a real-time flight
beside two lockstep flights lost its setpoint stream or its tracking margin in four
runs of six; two at a time leave each one CPU-bound neighbour at most."""
REALTIME_WORKERS = 1
"""Real-time modules at once. Alone they take 162 s of wall time and 48 s of CPU; two at a
time 95 s, every margin kept on a normal hour of this host (five runs), but on a slow
hour a sample's age grew 51.3 ms for a 50 ms delay (bound 1 ms) and a TCP-stall gap
reached 143 ms (bound 100); three at a time failed two pty tests (UART_MODULES)."""


def _session(name: str, marks: str, scratch: Path, extra: list[str]) -> list[str]:
    return [sys.executable, *BASE, "-m", f"{marks} and {EXCLUDED}",
            "--basetemp", str(scratch / name), "--junit-xml", str(scratch / f"{name}.xml"),
            *extra]


def counts(scratch: Path) -> dict[str, int]:
    """Tests, failures (and errors) and skipped over the sessions' JUnit files."""
    total = dict.fromkeys(("tests", "failures", "errors", "skipped"), 0)
    for name in ("main", "cpu", "realtime"):
        path = scratch / f"{name}.xml"
        if not path.is_file():
            continue
        for suite in ET.parse(path).getroot().iter("testsuite"):
            for key in total:
                total[key] += int(suite.get(key, 0))
    return total


def main(argv: list[str] | None = None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    root = Path(__file__).resolve().parents[1]
    scratch = Path(tempfile.mkdtemp(prefix="fwuav-test-"))
    cpu_log = scratch / "cpu.txt"
    cpu_cmd = ["nice", "-n", "19", *_session("cpu", "cpu", scratch, extra)]
    main_cmd = _session("main", "not cpu and not realtime", scratch,
                        ["-n", str(MAIN_WORKERS), "--dist", "loadfile", *extra])
    rt_cmd = _session("realtime", "realtime and not cpu", scratch,
                      ["-n", str(REALTIME_WORKERS), "--dist", "loadgroup", *extra])
    print(f"cpu tests at nice 19 beside the others; their output: {cpu_log}", flush=True)
    start = time.monotonic()
    with cpu_log.open("w") as out:
        cpu = subprocess.Popen(cpu_cmd, cwd=root, stdout=out, stderr=subprocess.STDOUT)
        try:
            main_code = subprocess.call(main_cmd, cwd=root)
            main_s = time.monotonic() - start
            cpu_code = cpu.wait()
            cpu_s = time.monotonic() - start
        finally:
            if cpu.poll() is None:
                cpu.kill()
                cpu.wait()
    print("\n--- cpu tests ---", flush=True)
    print(cpu_log.read_text(), flush=True)
    print(f"--- real-time tests, {REALTIME_WORKERS} at a time "
          f"(after {time.monotonic() - start:.0f} s) ---",
          flush=True)
    rt_code = subprocess.call(rt_cmd, cwd=root)
    total_s = time.monotonic() - start
    n = counts(scratch)
    print(f"main tests: exit {main_code} after {main_s:.0f} s; cpu tests: exit {cpu_code} "
          f"after {cpu_s:.0f} s; real-time tests: exit {rt_code}; all {total_s:.0f} s",
          flush=True)
    print(f"{n['tests'] - n['skipped'] - n['failures'] - n['errors']} passed, "
          f"{n['failures'] + n['errors']} failed, {n['skipped']} skipped "
          f"({n['tests']} tests) in {total_s:.0f} s", flush=True)
    return main_code or cpu_code or rt_code


if __name__ == "__main__":
    sys.exit(main())
