"""The round trip over real UDP, short: fw-sim flies an airframe 10-20 % off nominal,
fw-identify flies its excitation through the companion's session, records the .tlog and
fits it; fw-tune retunes MFPC-L1 on the fit (a small budget here; the full round trip is
`python -m fwuav_tools.identify_study`, docs/identify.md); MFPC-L1 with those gains flies
the true airframe. And --dry-run: the excitation printed, nothing sent."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from fwuav_tools.identify_study import TRUE_FACTORS, fly_true, true_airframe, write_airframe
from sim_vehicle.params import load_params
from tests.bridge_support import free_port
from tests.companion_support import LOCKSTEP, start_fw_sim, stop_gently

SPEEDUP = 10.0


def _identify(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fwuav_tools.identify", *args],
                          capture_output=True, text=True, timeout=timeout_s, check=False)


def _tune(params: str, out: str) -> None:
    r = subprocess.run([sys.executable, "-m", "fwuav_tools.tune_cli", "--params", params,
                        "--out", out, "--budget", "2", "--sweep", "0", "--jobs", "1"],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert "fw-tune: 2/2 flights" in r.stderr and "MPC model on" in r.stderr, r.stderr


def test_the_round_trip_identifies_retunes_and_flies_the_true_airframe(tmp_path) -> None:
    truth = true_airframe()
    true_toml = tmp_path / "true.toml"
    write_airframe(true_toml, truth, "test airframe")
    port = free_port()
    # in lockstep: at speed-up 10 a slow hour of this host starved the flight past PX4's
    # 1 s offboard-loss timer (0.1 s of wall time) once, beside three other modules
    sim = start_fw_sim(port, LOCKSTEP, "--params", str(true_toml))
    tlog, fit_toml, report = tmp_path / "f.tlog", tmp_path / "fit.toml", tmp_path / "fit.json"
    try:
        r = _identify("--connect", f"udpin:127.0.0.1:{port}", "--tlog", str(tlog), "--mass",
                      repr(truth.mass_kg), "--out", str(fit_toml), "--json", str(report),
                      "--lockstep")
    finally:
        sim_out = "".join(stop_gently(sim))
    assert r.returncode == 0, (r.stderr, r.stdout)
    assert "-- flown: duration; handed back" in r.stderr
    # taken to OFFBOARD, handed back to the hold it was taken from
    assert "mode OFFBOARD" in sim_out and "mode AUTO_LOITER" in sim_out, sim_out
    fit = load_params(fit_toml)
    for name in TRUE_FACTORS:  # [measured: within 0.3 % each]
        assert getattr(fit, name) == pytest.approx(getattr(truth, name), rel=0.03), name
    rates = json.loads(report.read_text())["rates_hz"]
    assert min(rates.values()) > 90.0, rates

    gains_fit, gains_true = tmp_path / "gains_fit.toml", tmp_path / "gains_true.toml"
    _tune(str(fit_toml), str(gains_fit))
    _tune(str(true_toml), str(gains_true))
    got, ref = fly_true(truth, gains_fit), fly_true(truth, gains_true)
    nominal = fly_true(truth, None)
    for path in got:
        assert got[path] <= 1.1 * ref[path] + 0.01, (path, got, ref, nominal)
        assert nominal[path] < 1.0  # the nominal gains fly it too, beside them


def test_a_dry_run_prints_the_excitation_and_sends_nothing(tmp_path) -> None:
    port = free_port()
    sim = start_fw_sim(port, SPEEDUP)
    try:
        r = _identify("--connect", f"udpin:127.0.0.1:{port}", "--tlog",
                      str(tmp_path / "dry.tlog"), "--dry-run")
    finally:
        sim_out = "".join(stop_gently(sim))
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert len(lines) > 3000 and all(x["message"]["type"] == "SET_ATTITUDE_TARGET"
                                     for x in lines)
    thrust = [x["message"]["thrust"] for x in lines]
    assert max(thrust) - min(thrust) > 0.2  # the wingbeat 3-2-1-1 and doublet
    assert "setpoints accepted 0 " in sim_out and "OFFBOARD" not in sim_out, sim_out
