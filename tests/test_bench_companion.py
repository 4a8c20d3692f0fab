"""fw-bench --only companion: a small flight pair gives positive figures (a shape check:
the cost is measured, not asserted)."""

from __future__ import annotations

import pytest

from fwuav_tools import bench
from fwuav_tools.bench_companion import bench_companion


def test_companion_section_is_wired_and_opt_in():
    assert "companion" in bench._sections()


def test_a_small_flight_pair_gives_positive_figures():
    out = bench_companion(1, short_s=2.0, long_s=6.0, speedup=4.0, modes=("zenoh_off",),
                          floor=False)
    assert out["rk4_step_us"] > 0 and out["repeats"] == 1
    row = out["zenoh_off"]
    for key in ("cpu_us_per_step", "rk4_steps_per_step", "cpu_us_per_message",
                "rk4_steps_per_message", "messages_per_step"):
        assert row[key] > 0, (key, out)
    assert row["rk4_steps_per_step"] * out["rk4_step_us"] == \
        pytest.approx(row["cpu_us_per_step"], rel=0.02)
