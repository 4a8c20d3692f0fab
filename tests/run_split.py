"""`make test`: every test of the suite, in two pytest sessions side by side.

The real-time tests (fw-sim and fw-companion as subprocesses, paced against the wall
clock) run in this terminal at normal priority, one at a time as before; the `cpu`
tests (tests/conftest.py CPU_MODULES: in-process flights, parsers, file loaders) run in
a second session at the lowest priority (nice 19), on what CPU the flights leave. On two
cores that halves the wall time without taking CPU from a flight's real-time steps:
Linux gives a nice-19 process about 1.5 % of a core that a nice-0 one wants.

The second session's output is kept in a file and printed when it ends; the exit code
is the first non-zero one of the two. Extra arguments go to both sessions.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

BASE = ["-m", "pytest", "-q", "-p", "no:cacheprovider", "--durations=15"]
EXCLUDED = "not e2e and not soak"


def main(argv: list[str] | None = None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    root = Path(__file__).resolve().parents[1]
    scratch = Path(tempfile.mkdtemp(prefix="fwuav-test-"))
    cpu_log = scratch / "cpu.txt"
    cpu_cmd = ["nice", "-n", "19", sys.executable, *BASE, "-m", f"cpu and {EXCLUDED}",
               "--basetemp", str(scratch / "cpu"), *extra]
    rt_cmd = [sys.executable, *BASE, "-m", f"not cpu and {EXCLUDED}",
              "--basetemp", str(scratch / "realtime"), *extra]
    print(f"cpu tests at nice 19 beside the real-time ones; their output: {cpu_log}",
          flush=True)
    with cpu_log.open("w") as out:
        cpu = subprocess.Popen(cpu_cmd, cwd=root, stdout=out, stderr=subprocess.STDOUT)
        try:
            rt_code = subprocess.call(rt_cmd, cwd=root)
            cpu_code = cpu.wait()
        finally:
            if cpu.poll() is None:
                cpu.kill()
                cpu.wait()
    print("\n--- cpu tests ---", flush=True)
    print(cpu_log.read_text(), flush=True)
    print(f"real-time tests: exit {rt_code}; cpu tests: exit {cpu_code}", flush=True)
    return rt_code or cpu_code


if __name__ == "__main__":
    sys.exit(main())
