"""6-DOF rigid-body dynamics of the flapping-wing vehicle (paper eqs 1-7, Table I).

State (12 floats): pn, pe, pd (NED, m); u, v, w (inertial velocity in body axes, m/s);
phi, theta, psi (rad); p, q, r (body rates, rad/s). Inputs: elevator, aileron, rudder
(rad) and the flapping forces (N) along body x and z (eq 1; `flapping.py`). Wind enters
only through the air-relative velocity: the steady part in NED, the gust part in body
axes, as in Beard & McLain. Aerodynamics: eq (4) forces with C_X, C_Z the stability-axis
lift and drag rotated into body axes, C_L(alpha) blended into flat-plate stall (B&M eq
4.9), C_D(alpha) = C_D_0 + C_D_alpha alpha; eq (7) moments.

The hot loop is plain float math in a closure with every constant bound locally: in
CPython that is several times faster than numpy on 12-element arrays
(`fw-bench --only sim` measures both; `dynamics_numpy.py` is the array twin).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from sim_vehicle.params import GRAVITY_MPS2, AirframeParams

Derivative = Callable[..., tuple[float, ...]]


class Dynamics:
    """Equations of motion (2), (3), (5), (6) with forces (1), (4) and moments (7)."""

    def __init__(self, params: AirframeParams, *, aero: bool = True) -> None:
        self.params = params
        self.aero = aero
        self.derivative: Derivative = self._build()

    def step(
        self, x: Sequence[float], dt: float, elevator: float, aileron: float, rudder: float,
        fx_flap: float, fz_flap: float, wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
        gust_body: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> list[float]:
        """One classic RK4 step; inputs and wind are held over the step."""
        der = self.derivative
        args = (elevator, aileron, rudder, fx_flap, fz_flap, *wind_ned, *gust_body)
        h2 = 0.5 * dt
        _, _, _, u, v, w, ph, th, ps, p, q, r = x
        # stages need only the 9 states the forces depend on (position does not enter)
        a = der(x, *args)
        b = der((0.0, 0.0, 0.0, u + h2 * a[3], v + h2 * a[4], w + h2 * a[5], ph + h2 * a[6],
                 th + h2 * a[7], ps + h2 * a[8], p + h2 * a[9], q + h2 * a[10],
                 r + h2 * a[11]), *args)
        c = der((0.0, 0.0, 0.0, u + h2 * b[3], v + h2 * b[4], w + h2 * b[5], ph + h2 * b[6],
                 th + h2 * b[7], ps + h2 * b[8], p + h2 * b[9], q + h2 * b[10],
                 r + h2 * b[11]), *args)
        d = der((0.0, 0.0, 0.0, u + dt * c[3], v + dt * c[4], w + dt * c[5], ph + dt * c[6],
                 th + dt * c[7], ps + dt * c[8], p + dt * c[9], q + dt * c[10],
                 r + dt * c[11]), *args)
        h6 = dt / 6.0
        return [x0 + h6 * (k1 + 2.0 * (k2 + k3) + k4) for x0, k1, k2, k3, k4 in zip(x, a, b, c, d)]

    def _build(self) -> Derivative:
        """The derivative as a closure over the parameters (fast attribute-free access)."""
        p = self.params
        _, g1, g2, g3, g4, g5, g6, g7, g8 = p.gammas
        hrs = 0.5 * p.rho * p.S_wing
        mg = p.mass_kg * GRAVITY_MPS2
        inv_m = 1.0 / p.mass_kg
        inv_jy = 1.0 / p.Jy
        aero = self.aero
        M, a0 = p.M, p.alpha0
        CL0, CLa, CLq, CLde = p.C_L_0, p.C_L_alpha, p.C_L_q, p.C_L_delta_e
        CD0, CDa, CDq, CDde = p.C_D_0, p.C_D_alpha, p.C_D_q, p.C_D_delta_e
        Cm0, Cma, Cmq, Cmde = p.C_m_0, p.C_m_alpha, p.C_m_q, p.C_m_delta_e
        CY0, CYb, CYp, CYr, CYda, CYdr = (p.C_Y_0, p.C_Y_beta, p.C_Y_p, p.C_Y_r,
                                          p.C_Y_delta_a, p.C_Y_delta_r)
        Cl0, Clb, Clp, Clr, Clda, Cldr = (p.C_ell_0, p.C_ell_beta, p.C_ell_p, p.C_ell_r,
                                          p.C_ell_delta_a, p.C_ell_delta_r)
        Cn0, Cnb, Cnp, Cnr, Cnda, Cndr = (p.C_n_0, p.C_n_beta, p.C_n_p, p.C_n_r,
                                          p.C_n_delta_a, p.C_n_delta_r)
        cw, bw = p.c, p.b
        sin, cos, sqrt, atan2, exp, asin = (math.sin, math.cos, math.sqrt, math.atan2,
                                            math.exp, math.asin)

        def deriv(x, de, da, dr, fxf, fzf, wn, we, wd, gu, gv, gw):
            _, _, _, u, v, w, phi, theta, psi, pr, qr, rr = x
            sphi, cphi, sth, cth = sin(phi), cos(phi), sin(theta), cos(theta)
            spsi, cpsi = sin(psi), cos(psi)
            r11, r12 = cth * cpsi, sphi * sth * cpsi - cphi * spsi
            r13 = cphi * sth * cpsi + sphi * spsi
            r21, r22 = cth * spsi, sphi * sth * spsi + cphi * cpsi
            r23 = cphi * sth * spsi - sphi * cpsi
            r32, r33 = sphi * cth, cphi * cth
            fx = -mg * sth + fxf
            fy = mg * r32
            fz = mg * r33 + fzf
            ell = m = n = 0.0
            if wn or we or wd:
                ur = u - (r11 * wn + r21 * we - sth * wd) - gu
                vr = v - (r12 * wn + r22 * we + r32 * wd) - gv
                wr = w - (r13 * wn + r23 * we + r33 * wd) - gw
            else:
                ur, vr, wr = u - gu, v - gv, w - gw
            va = sqrt(ur * ur + vr * vr + wr * wr)
            if aero and va > 0.1:
                alpha = atan2(wr, ur)
                sb = vr / va
                beta = asin(sb if -1.0 < sb < 1.0 else (1.0 if sb > 0 else -1.0))
                qs = hrs * va * va
                e1, e2 = exp(-M * (alpha - a0)), exp(M * (alpha + a0))
                sig = (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2))
                sa, ca = sin(alpha), cos(alpha)
                flat = 2.0 * sa * sa * ca
                if alpha < 0.0:
                    flat = -flat
                c2v, b2v = cw / (2.0 * va), bw / (2.0 * va)
                cl = (1.0 - sig) * (CL0 + CLa * alpha) + sig * flat + CLq * c2v * qr + CLde * de
                cd = CD0 + CDa * alpha + CDq * c2v * qr + CDde * de
                fx += qs * (cl * sa - cd * ca)
                fz -= qs * (cd * sa + cl * ca)
                bp, br = b2v * pr, b2v * rr
                fy += qs * (CY0 + CYb * beta + CYp * bp + CYr * br + CYda * da + CYdr * dr)
                ell = qs * bw * (Cl0 + Clb * beta + Clp * bp + Clr * br + Clda * da + Cldr * dr)
                m = qs * cw * (Cm0 + Cma * alpha + Cmq * c2v * qr + Cmde * de)
                n = qs * bw * (Cn0 + Cnb * beta + Cnp * bp + Cnr * br + Cnda * da + Cndr * dr)
            tq = sphi * qr + cphi * rr
            return (
                r11 * u + r12 * v + r13 * w,
                r21 * u + r22 * v + r23 * w,
                -sth * u + r32 * v + r33 * w,
                rr * v - qr * w + fx * inv_m,
                pr * w - rr * u + fy * inv_m,
                qr * u - pr * v + fz * inv_m,
                pr + tq * sth / cth,
                cphi * qr - sphi * rr,
                tq / cth,
                g1 * pr * qr - g2 * qr * rr + g3 * ell + g4 * n,
                g5 * pr * rr - g6 * (pr * pr - rr * rr) + m * inv_jy,
                g7 * pr * qr - g1 * qr * rr + g4 * ell + g8 * n,
            )
        return deriv


def air_data(
    x: Sequence[float], wind_ned: tuple[float, float, float],
    gust_body: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[float, float, float]:
    """Airspeed (m/s), angle of attack and sideslip (rad) of a state in a given wind."""
    u, v, w, phi, theta, psi = x[3], x[4], x[5], x[6], x[7], x[8]
    rot = body_to_ned(phi, theta, psi)
    wn, we, wd = wind_ned
    ur = u - (rot[0][0] * wn + rot[1][0] * we + rot[2][0] * wd) - gust_body[0]
    vr = v - (rot[0][1] * wn + rot[1][1] * we + rot[2][1] * wd) - gust_body[1]
    wr = w - (rot[0][2] * wn + rot[1][2] * we + rot[2][2] * wd) - gust_body[2]
    va = math.sqrt(ur * ur + vr * vr + wr * wr)
    if va < 1e-9:
        return 0.0, 0.0, 0.0
    return va, math.atan2(wr, ur), math.asin(max(-1.0, min(1.0, vr / va)))


def body_to_ned(phi: float, theta: float, psi: float) -> tuple[tuple[float, float, float], ...]:
    """Rotation matrix of eq (2): NED vector = R @ body vector."""
    sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    return (
        (cth * cpsi, sphi * sth * cpsi - cphi * spsi, cphi * sth * cpsi + sphi * spsi),
        (cth * spsi, sphi * sth * spsi + cphi * cpsi, cphi * sth * spsi - sphi * cpsi),
        (-sth, sphi * cth, cphi * cth),
    )


def ground_velocity_ned(x: Sequence[float]) -> tuple[float, float, float]:
    """Eq (2): the body velocity rotated into NED."""
    rot = body_to_ned(x[6], x[7], x[8])
    u, v, w = x[3], x[4], x[5]
    return tuple(r[0] * u + r[1] * v + r[2] * w for r in rot)  # type: ignore[return-value]
