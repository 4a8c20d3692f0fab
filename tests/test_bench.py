"""fw-bench writes its figures as JSON (a shape check: speed is measured, not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_sim_json_shape(tmp_path) -> None:
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "tools.bench", "--only", "sim", "--repeats", "1",
                        "--json", str(out)], capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 0, r.stderr
    sim = json.loads(out.read_text())["sim"]
    assert sim["sim_s"] == 160
    assert sim["wall_s_median"] > 0
    assert abs(sim["realtime_factor"] - 160 / sim["wall_s_median"]) < 1.0
    assert sim["dynamics_step_us_numpy"] > sim["dynamics_step_us_float"]
    assert "realtime_factor" in r.stdout
