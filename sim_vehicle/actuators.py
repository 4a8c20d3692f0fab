"""Actuators: limits and first-order lags, and the flapping stroke (eq 1).

Control surfaces and the wingbeat frequency follow their demands through first-order
lags (exact discretisation over the step). The flapping forces of eq (1) are kx f
along body x and kz f along body z; with a non-zero `flap_amplitude` they oscillate
at the wingbeat frequency, F (1 + A sin(phase)), whose cycle mean is the averaged
model's force.
"""

from __future__ import annotations

import math

from sim_vehicle.params import AirframeParams


class Actuators:
    """Actual surface deflections (rad), wingbeat frequency (Hz) and stroke phase (rad)."""

    def __init__(self, params: AirframeParams, dt_s: float) -> None:
        self.params = params
        self.dt_s = dt_s
        self._a_surf = 1.0 - math.exp(-dt_s / params.surface_tau_s)
        self._a_flap = 1.0 - math.exp(-dt_s / params.flap_tau_s)
        self.elevator = self.aileron = self.rudder = 0.0
        self.flap_freq_hz = 0.0
        self.phase_rad = 0.0

    def set(self, elevator: float, aileron: float, rudder: float, flap_freq_hz: float) -> None:
        """Set the actual positions (at reset, to trim)."""
        self.elevator, self.aileron, self.rudder = elevator, aileron, rudder
        self.flap_freq_hz = flap_freq_hz

    def update(self, elevator_c: float, aileron_c: float, rudder_c: float,
               flap_freq_c: float) -> None:
        """Advance one step towards the (limited) demands."""
        p, a = self.params, self._a_surf
        e = max(-p.elevator_max_rad, min(p.elevator_max_rad, elevator_c))
        ai = max(-p.aileron_max_rad, min(p.aileron_max_rad, aileron_c))
        r = max(-p.rudder_max_rad, min(p.rudder_max_rad, rudder_c))
        f = max(p.flap_freq_min_hz, min(p.flap_freq_max_hz, flap_freq_c))
        self.elevator += a * (e - self.elevator)
        self.aileron += a * (ai - self.aileron)
        self.rudder += a * (r - self.rudder)
        self.flap_freq_hz += self._a_flap * (f - self.flap_freq_hz)

    def flapping_forces(self) -> tuple[float, float]:
        """Eq (1) flapping forces (N) along body x and z over the coming step."""
        p, f = self.params, self.flap_freq_hz
        scale = 1.0
        if p.flap_amplitude > 0.0:
            mid_phase = self.phase_rad + math.pi * f * self.dt_s
            scale += p.flap_amplitude * math.sin(mid_phase)
        self.phase_rad = (self.phase_rad + 2.0 * math.pi * f * self.dt_s) % (2.0 * math.pi)
        return p.kx * f * scale, p.kz * f * scale
