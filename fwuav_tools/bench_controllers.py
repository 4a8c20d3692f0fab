"""fw-bench's controller section: per-step compute and closed-loop speed, side by side.

For each controller: a 160 s closed-loop circle flight (no wind) through the shared
flight loop, repeated N times in this run; per-step compute is the controller's own
time on every one of its 16 000 steps (median and 99th percentile over all repeats),
closed_loop_wall_s the median flight wall time (emulator + controller, scoring off).
The ratio mfpc-l1/mpc compares median step times measured in the same run.
"""

from __future__ import annotations

import statistics

from companion.controllers.base import controller_names, make_controller
from companion.flight_loop import FlightLoop, fly_in_process
from companion.trajectories import load_trajectory
from sim_vehicle.vehicle import SimVehicle

SIM_SECONDS = 160.0


def _flight(name: str) -> tuple[float, list[float]]:
    loop = FlightLoop(make_controller(name), load_trajectory("circle"), xtrack=False)
    result = fly_in_process(SimVehicle(), loop, SIM_SECONDS)
    return result.wall_s, loop.stats.compute_us


def _p99(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def bench_controllers(repeats: int) -> dict[str, object]:
    rows: dict[str, dict[str, float]] = {}
    walls: dict[str, list[float]] = {n: [] for n in controller_names()}
    steps: dict[str, list[float]] = {n: [] for n in controller_names()}
    for _ in range(repeats):  # interleaved, so machine noise hits every controller alike
        for name in controller_names():
            wall, compute = _flight(name)
            walls[name].append(wall)
            steps[name].extend(compute)
    for name in controller_names():
        wall = statistics.median(walls[name])
        rows[name] = {
            "step_us_median": round(statistics.median(steps[name]), 2),
            "step_us_p99": round(_p99(steps[name]), 2),
            "steps": len(steps[name]),
            "closed_loop_wall_s": round(wall, 4),
            "realtime_factor": round(SIM_SECONDS / wall, 1),
        }
    ratios = {}
    if "mfpc-l1" in rows and "mpc" in rows:
        ratios["mfpc-l1/mpc"] = round(rows["mfpc-l1"]["step_us_median"]
                                      / rows["mpc"]["step_us_median"], 3)
    if "mfpc-pd" in rows and "mpc" in rows:
        ratios["mfpc-pd/mpc"] = round(rows["mfpc-pd"]["step_us_median"]
                                      / rows["mpc"]["step_us_median"], 3)
    return {"controllers": rows, "ratios": ratios}
