"""Soak: 10 min of vehicle time at speed-up 5 (`make soak`; not part of `make test`).

fw-sim and fw-companion as subprocesses; their resident memory (VmRSS) is read every
second: after the first minute's warm-up it must stay flat (growth < 5 MB); the
companion's latency p99 per minute must not rise from the first minute to the last.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.bridge_support import free_port
from tests.companion_support import start_fw_sim, stop_gently

pytestmark = pytest.mark.soak
VEHICLE_S = 600.0
SPEEDUP = 5.0


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def test_ten_minutes_of_flight_keep_memory_and_latency_flat(tmp_path) -> None:
    port = free_port()
    sim = start_fw_sim(port, SPEEDUP)
    report = tmp_path / "soak.json"
    comp = subprocess.Popen([sys.executable, "-m", "companion.cli", "--connect",
                             f"udpin:127.0.0.1:{port}", "--duration", f"{VEHICLE_S:g}",
                             "--report", str(report), "--no-zenoh", "--trajectory", "circle"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rss: dict[str, list[tuple[float, float]]] = {"fw-sim": [], "fw-companion": []}
    t0 = time.monotonic()
    try:
        while comp.poll() is None and time.monotonic() - t0 < VEHICLE_S / SPEEDUP + 60.0:
            now = time.monotonic() - t0
            rss["fw-sim"].append((now, _rss_mb(sim.pid)))
            rss["fw-companion"].append((now, _rss_mb(comp.pid)))
            time.sleep(1.0)
        assert comp.wait(timeout=30) == 0
    finally:
        if comp.poll() is None:
            comp.kill()
            comp.wait()
        stop_gently(sim)
    warm_s = 60.0 / SPEEDUP  # the first minute of vehicle time
    growth = {}
    for name, series in rss.items():
        after = [mb for t, mb in series if t >= warm_s]
        growth[name] = max(after) - after[0]
    rep = json.loads(report.read_text())
    p99 = rep["latency_us_p99_per_minute"]
    print("soak:", {"rss_growth_mb": growth, "p99_per_minute_us": p99,
                    "rss_mb": {n: s[-1][1] for n, s in rss.items()}})
    assert rep["end_reason"] == "duration" and len(p99) == 10
    assert all(g < 5.0 for g in growth.values()), growth
    assert p99[-1] <= max(1.5 * p99[0], p99[0] + 500.0), p99  # no upward drift
