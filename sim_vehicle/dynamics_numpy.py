"""The array twin of `dynamics.Dynamics`: the same equations written with numpy.

Kept for one reason: to measure, side by side, what numpy costs on 12-element states
(`fw-bench --only sim`). The emulator flies the float version; a test checks that both
give the same trajectory.
"""

from __future__ import annotations

import numpy as np

from sim_vehicle.params import GRAVITY_MPS2, AirframeParams


class NumpyDynamics:
    """Eqs (1)-(7) on numpy arrays, integrated with RK4."""

    def __init__(self, params: AirframeParams) -> None:
        p = params
        self.p = p
        self.gam = np.array(p.gammas[1:])
        self.inertia_y = p.Jy

    def derivative(self, x: np.ndarray, controls: np.ndarray, wind_ned: np.ndarray,
                   gust_body: np.ndarray) -> np.ndarray:
        p, (g1, g2, g3, g4, g5, g6, g7, g8) = self.p, self.gam
        de, da, dr, fxf, fzf = controls
        theta = x[7]
        vel, rates = x[3:6], x[9:12]
        c, s = np.cos(x[6:9]), np.sin(x[6:9])
        rot = np.array([
            [c[1] * c[2], s[0] * s[1] * c[2] - c[0] * s[2], c[0] * s[1] * c[2] + s[0] * s[2]],
            [c[1] * s[2], s[0] * s[1] * s[2] + c[0] * c[2], c[0] * s[1] * s[2] - s[0] * c[2]],
            [-s[1], s[0] * c[1], c[0] * c[1]],
        ])
        mg = p.mass_kg * GRAVITY_MPS2
        force = np.array([-mg * s[1] + fxf, mg * c[1] * s[0], mg * c[1] * c[0] + fzf])
        moment = np.zeros(3)
        rel = vel - rot.T @ wind_ned - gust_body
        va = float(np.linalg.norm(rel))
        if va > 0.1:
            alpha = np.arctan2(rel[2], rel[0])
            beta = np.arcsin(np.clip(rel[1] / va, -1.0, 1.0))
            qs = 0.5 * p.rho * p.S_wing * va * va
            e1, e2 = np.exp(-p.M * (alpha - p.alpha0)), np.exp(p.M * (alpha + p.alpha0))
            sig = (1 + e1 + e2) / ((1 + e1) * (1 + e2))
            flat = 2 * np.sign(alpha) * np.sin(alpha) ** 2 * np.cos(alpha)
            c2v, b2v = p.c / (2 * va), p.b / (2 * va)
            pr, qr, rr = rates
            cl = ((1 - sig) * (p.C_L_0 + p.C_L_alpha * alpha) + sig * flat
                  + p.C_L_q * c2v * qr + p.C_L_delta_e * de)
            cd = p.C_D_0 + p.C_D_alpha * alpha + p.C_D_q * c2v * qr + p.C_D_delta_e * de
            lat = np.array([1.0, beta, b2v * pr, b2v * rr, da, dr])
            cy = np.array([p.C_Y_0, p.C_Y_beta, p.C_Y_p, p.C_Y_r, p.C_Y_delta_a, p.C_Y_delta_r])
            cell = np.array([p.C_ell_0, p.C_ell_beta, p.C_ell_p, p.C_ell_r, p.C_ell_delta_a,
                             p.C_ell_delta_r])
            cn = np.array([p.C_n_0, p.C_n_beta, p.C_n_p, p.C_n_r, p.C_n_delta_a, p.C_n_delta_r])
            sa, ca = np.sin(alpha), np.cos(alpha)
            force += qs * np.array([cl * sa - cd * ca, cy @ lat, -(cd * sa + cl * ca)])
            moment = qs * np.array([
                p.b * (cell @ lat),
                p.c * (p.C_m_0 + p.C_m_alpha * alpha + p.C_m_q * c2v * qr + p.C_m_delta_e * de),
                p.b * (cn @ lat),
            ])
        pr, qr, rr = rates
        ell, m, n = moment
        tq = s[0] * qr + c[0] * rr
        out = np.empty(12)
        out[0:3] = rot @ vel
        out[3:6] = np.cross(vel, rates) + force / p.mass_kg
        out[6:9] = (pr + tq * np.tan(theta), c[0] * qr - s[0] * rr, tq / c[1])
        out[9:12] = (g1 * pr * qr - g2 * qr * rr + g3 * ell + g4 * n,
                     g5 * pr * rr - g6 * (pr * pr - rr * rr) + m / self.inertia_y,
                     g7 * pr * qr - g1 * qr * rr + g4 * ell + g8 * n)
        return out

    def step(self, x: np.ndarray, dt: float, controls: np.ndarray, wind_ned: np.ndarray,
             gust_body: np.ndarray) -> np.ndarray:
        f = self.derivative
        k1 = f(x, controls, wind_ned, gust_body)
        k2 = f(x + 0.5 * dt * k1, controls, wind_ned, gust_body)
        k3 = f(x + 0.5 * dt * k2, controls, wind_ned, gust_body)
        k4 = f(x + dt * k3, controls, wind_ned, gust_body)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
