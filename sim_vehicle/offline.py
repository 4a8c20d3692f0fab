"""The offline flight: the paper's circle flown in-process by the autopilot's orbit guidance.

This is the emulator's self-check and the first demo: 160 s from Table II along eq (26)
(R = 450 m, omega = pi/50, 120 m), the autopilot steering along the circle's tangent
with along-track speed feedback. It reports the position error against the reference
point at the same time (RMSE, max) and the radial (cross-track) error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.guidance import OrbitGuidance, paper_circle
from sim_vehicle.params import AirframeParams
from sim_vehicle.vehicle import SimVehicle
from sim_vehicle.wind import WindModel


@dataclass(frozen=True, slots=True)
class OfflineResult:
    sim_s: float
    steps: int
    rmse_m: float
    rmse_settled_m: float
    max_err_m: float
    xtrack_rmse_m: float
    max_xtrack_settled_m: float


def fly_offline_circle(
    duration_s: float = 160.0, params: AirframeParams | None = None,
    wind: WindModel | str | None = None, seed: int = 0, dt: float = 0.01,
    settle_s: float = 20.0,
) -> OfflineResult:
    """Fly the eq (26) circle with the autopilot's orbit guidance; return error statistics."""
    sim = SimVehicle(params, wind, dt=dt, seed=seed)
    orbit, omega = paper_circle()
    guidance = OrbitGuidance(orbit, orbit.radius_m * omega, omega_radps=omega)
    state = sim.reset()
    n = round(duration_s / dt)
    sq = sq_settled = sq_xt = 0.0
    n_settled = 0
    max_err = max_xt_settled = 0.0
    for _ in range(n):
        state = sim.step(guidance.command(state))
        rn, re = guidance.reference(state.time_s)
        err = math.hypot(state.north_m - rn, state.east_m - re)
        xt = math.hypot(state.north_m - orbit.centre_n_m,
                        state.east_m - orbit.centre_e_m) - orbit.radius_m
        sq += err * err
        sq_xt += xt * xt
        max_err = max(max_err, err)
        if state.time_s > settle_s:
            sq_settled += err * err
            n_settled += 1
            max_xt_settled = max(max_xt_settled, abs(xt))
    return OfflineResult(
        sim_s=n * dt, steps=n, rmse_m=math.sqrt(sq / n),
        rmse_settled_m=math.sqrt(sq_settled / max(n_settled, 1)), max_err_m=max_err,
        xtrack_rmse_m=math.sqrt(sq_xt / n), max_xtrack_settled_m=max_xt_settled,
    )
