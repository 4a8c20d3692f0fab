"""fw-bench writes its figures as JSON (a shape check: speed is measured, not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def test_bench_sim_json_shape(tmp_path) -> None:
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "fwuav_tools.bench", "--only", "sim",
                        "--repeats", "1", "--json", str(out)], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    sim = json.loads(out.read_text())["sim"]
    assert sim["sim_s"] == 160
    assert sim["wall_s_median"] > 0
    assert abs(sim["realtime_factor"] - 160 / sim["wall_s_median"]) < 1.0
    assert sim["dynamics_step_us_numpy"] > sim["dynamics_step_us_float"]
    assert "realtime_factor" in r.stdout


def test_bench_controllers_json_shape(tmp_path) -> None:
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "fwuav_tools.bench", "--only", "controllers",
                        "--repeats", "1", "--json", str(out)], capture_output=True, text=True,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert set(data["controllers"]) == {"pid", "mfac", "mfpc-pd", "mfpc-l1", "mpc"}
    for row in data["controllers"].values():
        assert row["steps"] >= 5000
        assert row["step_us_p99"] >= row["step_us_median"] > 0
        assert abs(row["realtime_factor"] - 160 / row["closed_loop_wall_s"]) < 1.0
    assert data["ratios"]["mfpc-l1/mpc"] == pytest.approx(
        data["controllers"]["mfpc-l1"]["step_us_median"]
        / data["controllers"]["mpc"]["step_us_median"], rel=0.01)
