"""A lower bound on any controller's whole-run circle RMSE, from the acceleration limit.

The paper's circle (eq 26) moves its reference at R omega = 28.3 m/s from t = 0, while
Table II starts the vehicle at 25.0 m/s. Holding altitude, the vehicle can gain speed
no faster than in level flight at full flapping frequency: the angle of attack alpha is
the one at which lift and the flapping force's normal component carry the weight, and
then m a_max = kx f_max cos(alpha) + kz f_max sin(alpha) - D (eq 1's body-z force has a
component along the flight path), with the most favourable elevator drag. It ignores
the flapping lag and the pitch transient, so it overestimates the acceleration and the
bound below is safe for any controller that holds altitude.

A vehicle that dips by up to dh below the reference altitude may trade that height for
speed: V <= sqrt(V_level^2 + 2 g dh). Any path flown from the origin up to time t has
length at most s(t) = int V dt, so the vehicle is at most s(t) from the origin, while
the reference is at the chord 2 R sin(omega t / 2): the error is at least
chord(t) - s(t) whenever that is positive. `python -m tools.bounds` prints the bound on
the RMSE over the run for dh = 0 and for a 2 m dip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.params import GRAVITY_MPS2, AirframeParams
from sim_vehicle.vehicle import TABLE_II


@dataclass(frozen=True, slots=True)
class StartBound:
    rmse_lower_bound_m: float
    max_error_lower_bound_m: float
    catch_up_s: float
    a_max_start_mps2: float


def level_full_flap_accel(p: AirframeParams, airspeed_mps: float) -> float:
    """Along-path acceleration (m/s^2) in level flight at the top flapping frequency."""
    return level_flap_accel_at(p, airspeed_mps, p.flap_freq_max_hz)


def circle_start_bound(params: AirframeParams | None = None, radius_m: float = 450.0,
                       omega_radps: float = math.pi / 50.0, duration_s: float = 160.0,
                       dt: float = 0.01, altitude_loss_m: float = 0.0) -> StartBound:
    p = params or AirframeParams()
    speeds = [20.0 + 0.5 * k for k in range(41)]  # 20..40 m/s
    accel = [level_full_flap_accel(p, v) for v in speeds]

    def a_of(v: float) -> float:
        i = min(max(int((v - speeds[0]) / 0.5), 0), len(speeds) - 2)
        w = (v - speeds[i]) / 0.5
        return max(0.0, accel[i] * (1 - w) + accel[i + 1] * w)

    v = math.hypot(TABLE_II.u_mps, TABLE_II.w_mps)
    a0 = a_of(v)
    s = sq = worst = 0.0
    catch_up = 0.0
    n = round(duration_s / dt)
    for k in range(1, n + 1):
        v += a_of(v) * dt
        s += math.sqrt(v * v + 2.0 * GRAVITY_MPS2 * altitude_loss_m) * dt
        t = k * dt
        gap = max(0.0, 2.0 * radius_m * math.sin(omega_radps * t / 2.0) - s)
        if gap > 0.0:
            catch_up = t
        sq += gap * gap
        worst = max(worst, gap)
    return StartBound(math.sqrt(sq / n), worst, catch_up, a0)


def crosswind_causal_estimate(rate_max_mps2: float, tau_s: float | None = None,
                              radius_m: float = 450.0, omega_radps: float = math.pi / 50.0,
                              duration_s: float = 160.0, dt: float = 0.01,
                              settle_s: float = 20.0) -> tuple[float, tuple[float, ...]]:
    """Along-track RMSE after settle_s of the best of a family of causal controllers
    that know more than ours: the wind now and its rate, exactly.

    The same 1-D picture as crosswind_along_track_bound, but with no foresight: the
    airspeed command is V_ref - w - tau dw/dt (the wind's along-track part fed forward,
    the inner loop's first-order lag tau led) + kp e + kd de/dt, slewed at rate_max
    (the shared airspeed-command limit of config/gains.toml); the airspeed follows it
    with lag tau (default: the gains' mpc.tau_airspeed_s, identified on the emulator).
    (kp, kd) from a grid.
    An estimate for controllers that do not anticipate the wind, not a bound: a law
    that learned eq 27's period could do better.
    """
    from companion.controllers.gains import load_gains
    from sim_vehicle.wind import CrossWind

    if tau_s is None:
        tau_s = load_gains().mpc.tau_airspeed_s
    v_ref = radius_m * omega_radps
    n = round(duration_s / dt)
    wind = [CrossWind.lateral_mps(k * dt) * math.sin(omega_radps * k * dt) for k in range(n)]
    va0 = math.hypot(TABLE_II.u_mps, TABLE_II.w_mps)
    dv = rate_max_mps2 * dt
    first = round(settle_s / dt)

    def rmse(kp: float, kd: float) -> float:
        e, v, vc, sq, w_prev = 0.0, va0, va0, 0.0, wind[0]
        for k in range(n):
            w = wind[k]
            e_dot = v_ref - v - w  # > 0: falling behind
            want = v_ref - w - tau_s * (w - w_prev) / dt + kp * e + kd * e_dot
            w_prev = w
            vc += dv if want - vc > dv else -dv if want - vc < -dv else want - vc
            v += dt * (vc - v) / tau_s
            e += dt * e_dot
            if k >= first:
                sq += e * e
        return math.sqrt(sq / (n - first))

    best = min((rmse(kp, kd), kp, kd) for kp in (0.01, 0.03, 0.05, 0.1, 0.3, 1.0, 3.0)
               for kd in (0.0, 0.3, 1.0, 2.0))
    return best[0], best[1:]


def main() -> int:
    whole, settled = crosswind_along_track_bound()
    print(f"crosswind circle (eq 27): least along-track RMSE {whole:.4f} m over the run, "
          f"{settled:.4f} m after 20 s (1-D estimate, acceleration-limited airspeed)")
    from companion.controllers.gains import load_gains

    rate = load_gains().limits.airspeed_rate_max_mps2
    for r in (rate, 3.0):
        est, (kp, kd) = crosswind_causal_estimate(r)
        print(f"crosswind circle, airspeed command slewed at {r:g} m/s^2, no foresight, wind "
              f"known exactly now: along-track RMSE after 20 s {est:.4f} m (kp {kp:g}, "
              f"kd {kd:g}; 1-D estimate, not a bound)")
    for dh in (0.0, 2.0):
        b = circle_start_bound(altitude_loss_m=dh)
        print(f"circle from Table II, altitude dip <= {dh:.0f} m: a_max at 25 m/s = "
              f"{b.a_max_start_mps2:.3f} m/s^2 (level, full flapping); any controller's "
              f"error is >= {b.max_error_lower_bound_m:.3f} m at worst and its whole-run "
              f"RMSE >= {b.rmse_lower_bound_m:.4f} m (no catching up before "
              f"t = {b.catch_up_s:.2f} s)")
    return 0



def level_flap_accel_at(p: AirframeParams, airspeed_mps: float, flap_hz: float) -> float:
    """Along-path acceleration in level flight at a given flapping frequency."""
    qs = 0.5 * p.rho * airspeed_mps**2 * p.S_wing

    def excess_lift(alpha: float) -> float:
        return (qs * (p.C_L_0 + p.C_L_alpha * alpha) + p.kx * flap_hz * math.sin(alpha)
                - p.kz * flap_hz * math.cos(alpha) - p.mass_kg * GRAVITY_MPS2)

    lo, hi = -0.3, p.alpha0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if excess_lift(mid) > 0.0 else (mid, hi)
    alpha = 0.5 * (lo + hi)
    cd = p.C_D_0 + p.C_D_alpha * alpha - abs(p.C_D_delta_e) * p.elevator_max_rad
    return (p.kx * flap_hz * math.cos(alpha) + p.kz * flap_hz * math.sin(alpha)
            - qs * cd) / p.mass_kg


def crosswind_along_track_bound(params: AirframeParams | None = None, radius_m: float = 450.0,
                                omega_radps: float = math.pi / 50.0, duration_s: float = 160.0,
                                dt: float = 0.1, settle_s: float = 20.0) -> tuple[float, float]:
    """Least along-track RMSE (whole run, after settle_s) on the circle in eq 27's wind.

    A one-dimensional estimate, not a strict bound: the vehicle flies the circle and
    its ground speed along the track is its airspeed (less the crab the cross component
    costs, linearised) plus the wind's along-track component. Airspeed changes no faster
    than level flight allows at full and at zero flapping (the largest rates over
    20-38 m/s). A QP (OSQP) picks the airspeed history that minimises the squared
    along-track error; a real controller also carries cross-track error.
    """
    import numpy as np
    import osqp
    from scipy import sparse  # osqp depends on scipy

    from sim_vehicle.wind import CrossWind

    p = params or AirframeParams()
    speeds = [20.0 + 0.5 * k for k in range(37)]
    a_up = max(level_flap_accel_at(p, v, p.flap_freq_max_hz) for v in speeds)
    a_down = -min(level_flap_accel_at(p, v, p.flap_freq_min_hz) for v in speeds)
    n = round(duration_s / dt)
    t = np.arange(1, n + 1) * dt
    v_ref = radius_m * omega_radps
    chi = omega_radps * t  # course of the clockwise circle from north
    w = np.array([CrossWind.lateral_mps(x) for x in t])
    w_along, w_cross = w * np.sin(chi), w * np.cos(chi)
    va0 = math.hypot(TABLE_II.u_mps, TABLE_II.w_mps)
    # variables x = [v_1..v_n, e_1..e_n]: airspeed and along-track error, with
    # e_k = e_{k-1} + dt (c_k - v_k) (c = reference speed less the wind's help) and
    # rate limits on v_k - v_{k-1} (v_0 = the Table II airspeed); minimise sum e^2
    c = v_ref - w_along + w_cross**2 / (2.0 * v_ref)
    eye = sparse.identity(n, format="csc")
    diff = sparse.diags([np.ones(n), -np.ones(n - 1)], [0, -1], format="csc")
    zero = sparse.csc_matrix((n, n))
    a_mat = sparse.vstack([sparse.hstack([diff, zero]), sparse.hstack([dt * eye, diff])],
                          format="csc")
    lo = np.r_[va0 - a_down * dt, -a_down * dt * np.ones(n - 1), dt * c]
    hi = np.r_[va0 + a_up * dt, a_up * dt * np.ones(n - 1), dt * c]
    quad = sparse.block_diag([zero, eye], format="csc")
    solver = osqp.OSQP()
    solver.setup(P=quad, q=np.zeros(2 * n), A=a_mat, l=lo, u=hi, verbose=False,
                 eps_abs=1e-5, eps_rel=1e-5, max_iter=400000, polishing=True)
    e = solver.solve(raise_error=True).x[n:]
    whole = float(np.sqrt(np.mean(e**2)))
    settled = float(np.sqrt(np.mean(e[t >= settle_s] ** 2)))
    return whole, settled


if __name__ == "__main__":
    raise SystemExit(main())
