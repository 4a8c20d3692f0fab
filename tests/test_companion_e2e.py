"""fw-sim and fw-companion as subprocesses, over real UDP on 127.0.0.1.

Each flight is the paper's circle with MFPC-L1, 160 s of vehicle time. The reference
figure is the same scenario flown in-process by the same controller and flight loop:
the emulator's firmware loiters from its Table II start up to the vehicle time the
companion anchored its trajectory at, then the controller takes over, the trajectory
anchored on that state (tests/companion_support.py: fly_like_report). The emulator
and the companion each run on a core of their own (fw-companion --cpu), as the
autopilot and the companion computer are separate boards.

`make test` flies at speed-up 5 (the demo's); the issue's stress figure, speed-up 20,
is `make e2e`: a sample then comes every 0.5 ms of wall time and the companion needs
~0.3 ms of CPU for it, so on a shared 2-core machine whose speed drifts by 2x over
minutes (the emulator's RK4 step measured 17.7 us at one time, 28 us at another) the
same code meets the targets at one hour and not the next.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fwuav_tools.bench_zenoh import two_cores
from tests.bridge_support import free_port
from tests.companion_support import (
    fly_like_report,
    run_companion,
    start_fw_sim,
    stop_gently,
)

DURATION_S = "160"
# Real-time flights over real sockets: on a shared 2-core machine a run disturbed by
# other load is flown again (up to twice) before it counts as a failure.
pytestmark = pytest.mark.flaky(reruns=2)
SPEEDUPS = [5.0, pytest.param(20.0, marks=pytest.mark.e2e)]

CORES = two_cores()


@pytest.fixture(params=SPEEDUPS, ids=lambda s: f"speedup{s:g}")
def fw_sim(request):
    """A fw-sim at the speed-up sending to a free UDP port (on a core of its own); that
    port."""
    port = free_port()
    proc = start_fw_sim(port, request.param, cpu=CORES[0] if CORES else None)
    try:
        yield port
    finally:
        stop_gently(proc)


def _fly(port: int, tmp_path: Path, setpoint: str, *, tlog: bool = False) -> dict:
    report, log = tmp_path / "report.json", tmp_path / "flight.tlog"
    extra = ["--tlog", str(log)] if tlog else []
    if CORES:
        extra += ["--cpu", str(CORES[1])]
    r = run_companion("--connect", f"udpin:127.0.0.1:{port}", "--setpoint", setpoint,
                      "--duration", DURATION_S, "--report", str(report), "--timeout", "10",
                      *extra, timeout_s=160.0)
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    rep["tlog"] = log
    return rep


def _within_10_percent(value: float, reference: float) -> bool:
    return abs(value - reference) <= max(0.10 * reference, 0.05)


def _mavlogdump(tlog: Path, kind: str) -> list[dict]:
    tool = Path(sys.executable).parent / "mavlogdump.py"
    r = subprocess.run([sys.executable, str(tool), "--format", "json", "--types", kind,
                        "--source-component", "191", str(tlog)],
                       capture_output=True, text=True, timeout=120, check=True)
    return [json.loads(line)["data"] for line in r.stdout.splitlines() if line.strip()]


def _check_flight(rep: dict, setpoint: str) -> None:
    reference = fly_like_report(rep, attitude=setpoint == "attitude",
                                duration_s=float(DURATION_S))
    seen = {k: rep[k] for k in ("rmse_m", "latency_us_median", "latency_us_p99", "steps",
                                "missed_steps", "late_samples", "rejected_setpoints")}
    seen["in_process_rmse_m"] = reference.rmse_m
    seen = str(seen)  # all of it in a failure message (and shown by pytest -rP)
    print(setpoint, seen)
    assert rep["setpoint"] == setpoint and rep["end_reason"] == "duration", seen
    assert rep["handback"] == "ACCEPTED"
    assert rep["sim_s"] == pytest.approx(160.0, abs=0.02)
    assert reference.steps == 16000
    assert _within_10_percent(rep["rmse_m"], reference.rmse_m), seen
    assert rep["missed_steps"] == 0 and rep["steps"] == 16000, seen
    assert rep["latency_us_p99"] <= 2000.0, seen
    assert rep["rejected_setpoints"] == 0, seen


def test_velocity_flight_matches_the_in_process_figure(fw_sim, tmp_path) -> None:
    rep = _fly(fw_sim, tmp_path, "velocity", tlog=True)
    # the .tlog replays with pymavlink's mavlogdump.py and holds every setpoint sent
    sent = _mavlogdump(rep["tlog"], "SET_POSITION_TARGET_LOCAL_NED")
    assert len(sent) >= rep["steps"] > 15000  # every step's setpoint, after the hold stream
    assert {m["type_mask"] for m in sent} == {3555}
    assert {(m["target_system"], m["target_component"]) for m in sent} == {(1, 1)}
    assert all(18.0 - 1e-3 <= (m["vx"] ** 2 + m["vy"] ** 2) ** 0.5 <= 35.0 + 1e-3
               for m in sent[-rep["steps"]:])
    assert all(abs(m["z"] + 120.0) < 1.0 for m in sent)
    _check_flight(rep, "velocity")


def test_attitude_flight_matches_the_in_process_figure(fw_sim, tmp_path) -> None:
    _check_flight(_fly(fw_sim, tmp_path, "attitude"), "attitude")
