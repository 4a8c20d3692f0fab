"""The emulated autopilot firmware: flight modes, offboard rules, failsafe, parameters.

Pure logic over the in-process vehicle (no sockets): the MAVLink endpoint feeds it
setpoints and commands and reads its state, statustext events and parameters. The rules
follow PX4:
- Offboard entry only after a setpoint stream of >= 2 Hz for > 1 s (COM_OF_LOSS_T
  style bookkeeping on sim time); while in OFFBOARD, setpoint loss longer than
  COM_OF_LOSS_T (default 1 s) -> AUTO_LOITER centred on the current position, with a
  STATUSTEXT.
- A rejected setpoint (NaN, out of range, unsupported frame/mask) is counted (by reason
  code), reported (at most one STATUSTEXT event per REJECT_REPORT_INTERVAL_S of sim
  time, with how many were not reported), and the last valid setpoint stays active.
- The vehicle starts airborne and armed in AUTO_LOITER around its start point (a
  hand-launched flapping-wing); disarming in the air needs the force flag.
- MANUAL / STABILIZED hold wings level at trim pitch and thrust (no RC here); ALTCTL
  holds altitude and trim airspeed with wings level; POSCTL holds course and altitude;
  AUTO_LOITER orbits the loiter point (NAV_LOITER_RAD); AUTO_RTL flies home and
  orbits it; AUTO_MISSION has no mission and behaves as AUTO_LOITER.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, field, replace

from mavlink_bridge.errors import ConfigError
from mavlink_bridge.vocabulary import AttitudeCommand, Command, GuidanceCommand, VehicleState
from sim_vehicle.autopilot import AutopilotGains
from sim_vehicle.guidance import Orbit, OrbitGuidance
from sim_vehicle.vehicle import SimVehicle

MODES = ("MANUAL", "STABILIZED", "ALTCTL", "POSCTL", "AUTO_LOITER", "AUTO_RTL",
         "AUTO_MISSION", "OFFBOARD")
REJECT_REPORT_INTERVAL_S = 1.0
"""Sim seconds between two 'setpoint rejected' events (a bad stream must not flood)."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One firmware parameter: PX4-style name, default, range, unit, description."""

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    gain: str | None = None  # the AutopilotGains field it sets, if any


_FAILSAFE_PARAMS = (
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "s", "offboard setpoint loss timeout"),
    ParamSpec("NAV_LOITER_RAD", 150.0, 60.0, 2000.0, "m", "loiter radius"),
    ParamSpec("FW_AIRSPD_TRIM", 25.0, 15.0, 40.0, "m/s", "loiter / hold airspeed"),
    ParamSpec("FW_AIRSPD_MIN", 15.0, 10.0, 30.0, "m/s", "minimum accepted airspeed"),
    ParamSpec("FW_AIRSPD_MAX", 40.0, 20.0, 60.0, "m/s", "maximum accepted airspeed"),
)
_GAIN_NAMES = {
    "roll_kp": "FW_R_KP", "roll_kd": "FW_R_KD", "course_kp": "FW_CRS_KP",
    "course_ki": "FW_CRS_KI", "yaw_damper_kr": "FW_YAW_KR", "yaw_damper_p_wo": "FW_YAW_PWO",
    "pitch_kp": "FW_P_KP", "pitch_kd": "FW_P_KD", "altitude_kp": "FW_ALT_KP",
    "altitude_ki": "FW_ALT_KI", "airspeed_kp": "FW_SPD_KP", "airspeed_ki": "FW_SPD_KI",
    "roll_max_rad": "FW_R_LIM", "pitch_max_rad": "FW_P_LIM", "climb_pitch_max_rad":
    "FW_CLMB_P_LIM", "altitude_int_max": "FW_ALT_IMAX",
}


def param_specs(gains: AutopilotGains) -> tuple[ParamSpec, ...]:
    """The parameter table: failsafe settings, then every autopilot gain."""
    specs = list(_FAILSAFE_PARAMS)
    for gain, name in _GAIN_NAMES.items():
        value = float(getattr(gains, gain))
        span = max(abs(value) * 10.0, 1.0)
        specs.append(ParamSpec(name, value, -span, span, "", f"autopilot {gain}", gain))
    return tuple(specs)


@dataclass
class FirmwareCounters:
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    offboard_losses: int = 0
    last_reject_reason: str = ""
    rejected_by_code: dict[str, int] = field(default_factory=dict)


@dataclass
class _Stream:
    """Setpoint arrival times (sim s) over the last 1.5 s (older ones are pruned)."""

    times: deque[float] = field(default_factory=deque)

    def add(self, now: float) -> None:
        self.times.append(now)
        while self.times and now - self.times[0] > 1.5:
            self.times.popleft()

    def healthy(self, now: float) -> bool:
        """>= 2 Hz for more than 1 s: every gap < 0.5 s over a window longer than 1 s."""
        recent = [t for t in self.times if now - t <= 1.5]
        if len(recent) < 3 or now - recent[-1] >= 0.5 or recent[-1] - recent[0] <= 1.0:
            return False
        return all(b - a < 0.5 for a, b in itertools.pairwise(recent))


class Firmware:
    """Modes, offboard handling and parameters around a `SimVehicle`."""

    def __init__(self, vehicle: SimVehicle) -> None:
        self.vehicle = vehicle
        self.specs = {s.name: s for s in param_specs(vehicle.autopilot.gains)}
        self.params = {name: s.default for name, s in self.specs.items()}
        self.counters = FirmwareCounters()
        self.events: deque[tuple[int, str]] = deque(maxlen=100)  # (MAV_SEVERITY, text)
        self.reset()

    # -- lifecycle ------------------------------------------------------------------
    def reset(self) -> VehicleState:
        self.state = self.vehicle.reset()
        self.armed = True
        self.home = (self.state.north_m, self.state.east_m, self.state.altitude_m)
        self.setpoint: Command | None = None
        self.setpoint_time_s = -math.inf
        self.active_command: Command | None = None  # what the inner loop flew last step
        self._reject_report_s = -math.inf
        self._unreported = 0
        self._stream = _Stream()
        self._hold: Command | None = None
        self._orbit: OrbitGuidance | None = None
        self.mode = "AUTO_LOITER"
        self._enter(self.mode)
        return self.state

    # -- inputs ----------------------------------------------------------------------
    def on_setpoint(self, command: Command) -> None:
        """A valid setpoint arrived (the endpoint has decoded and range-checked it)."""
        self._check_airspeed(command)
        self.setpoint = command
        self.setpoint_time_s = self.state.time_s
        self._stream.add(self.state.time_s)
        self.counters.setpoints_accepted += 1

    def _check_airspeed(self, command: Command) -> None:
        if isinstance(command, GuidanceCommand):
            lo, hi = self.params["FW_AIRSPD_MIN"], self.params["FW_AIRSPD_MAX"]
            if not lo <= command.airspeed_mps <= hi:
                raise ConfigError(f"airspeed {command.airspeed_mps:.1f} m/s outside "
                                  f"[{lo:g}, {hi:g}]")

    def on_setpoint_rejected(self, reason: str, code: str = "invalid") -> None:
        """Count a refused setpoint; report it unless one was reported < 1 s ago."""
        c = self.counters
        c.setpoints_rejected += 1
        c.last_reject_reason = reason
        c.rejected_by_code[code] = c.rejected_by_code.get(code, 0) + 1
        now = self.state.time_s
        if now - self._reject_report_s < REJECT_REPORT_INTERVAL_S:
            self._unreported += 1
            return
        more = f" (+{self._unreported} more)" if self._unreported else ""
        self.events.append((4, f"setpoint rejected: {reason}{more}"))
        self._reject_report_s, self._unreported = now, 0

    def set_mode(self, mode: str) -> tuple[bool, str]:
        """Switch mode; OFFBOARD needs a healthy setpoint stream (as PX4)."""
        if mode not in MODES:
            return False, f"unknown mode {mode}"
        if mode == "OFFBOARD" and not self._stream.healthy(self.state.time_s):
            self.events.append((4, "Offboard refused: no setpoint stream"))
            return False, "no offboard setpoint stream (>= 2 Hz for > 1 s)"
        if mode != self.mode:
            self.mode = mode
            self._enter(mode)
            self.events.append((6, f"mode {mode}"))
        return True, ""

    def arm(self, armed: bool, force: bool = False) -> tuple[bool, str]:
        if not armed and self.armed and not force:
            return False, "disarm refused in flight (use force)"
        self.armed = armed
        return True, ""

    def change_speed(self, airspeed_mps: float) -> tuple[bool, str]:
        lo, hi = self.params["FW_AIRSPD_MIN"], self.params["FW_AIRSPD_MAX"]
        if not (math.isfinite(airspeed_mps) and lo <= airspeed_mps <= hi):
            return False, f"airspeed outside [{lo:g}, {hi:g}]"
        self.params["FW_AIRSPD_TRIM"] = airspeed_mps
        if self._orbit is not None:
            self._orbit.airspeed_mps = airspeed_mps
        if self._hold is not None:
            self._hold = replace(self._hold, airspeed_mps=airspeed_mps)
        return True, ""

    def set_param(self, name: str, value: float) -> tuple[bool, str]:
        spec = self.specs.get(name)
        if spec is None:
            return False, f"unknown parameter {name}"
        if not (math.isfinite(value) and spec.minimum <= value <= spec.maximum):
            return False, f"{name} outside [{spec.minimum:g}, {spec.maximum:g}]"
        self.params[name] = float(value)
        if spec.gain is not None:
            ap = self.vehicle.autopilot
            ap.gains = replace(ap.gains, **{spec.gain: float(value)})
        elif name == "NAV_LOITER_RAD" and self._orbit is not None:
            self._orbit.orbit = replace(self._orbit.orbit, radius_m=float(value))  # same centre
        return True, ""

    # -- stepping --------------------------------------------------------------------
    def step(self) -> VehicleState:
        """Advance one dt in the current mode (and apply the offboard failsafe)."""
        now = self.state.time_s
        if self.mode == "OFFBOARD" and now - self.setpoint_time_s > self.params["COM_OF_LOSS_T"]:
            self.counters.offboard_losses += 1
            self.mode = "AUTO_LOITER"
            self._enter(self.mode)
            self.events.append((2, "Offboard setpoint lost: loitering"))
        self.active_command = self._command()
        self.state = self.vehicle.step(self.active_command)
        return self.state

    def _command(self) -> Command:
        if self.mode == "OFFBOARD" and self.setpoint is not None:
            return self.setpoint
        if self._orbit is not None:
            return self._orbit.command(self.state)
        assert self._hold is not None
        return self._hold

    def _enter(self, mode: str) -> None:
        s, trim = self.state, self.vehicle.trim
        speed = self.params["FW_AIRSPD_TRIM"]
        self._orbit = self._hold = None
        if mode in ("AUTO_LOITER", "AUTO_MISSION"):
            self._orbit = self._orbit_around(s.north_m, s.east_m, s.altitude_m, speed)
        elif mode == "AUTO_RTL":
            self._orbit = self._orbit_around(*self.home, speed)
        elif mode in ("MANUAL", "STABILIZED"):
            p = self.vehicle.params
            thrust = (trim.flap_freq_hz - p.flap_freq_min_hz) / (
                p.flap_freq_max_hz - p.flap_freq_min_hz)
            self._hold = AttitudeCommand(0.0, trim.state[7], s.yaw_rad, thrust)
        elif mode in ("ALTCTL", "POSCTL"):
            self._hold = GuidanceCommand(speed, s.course_rad, s.altitude_m)
        # OFFBOARD flies self.setpoint

    def _orbit_around(self, north: float, east: float, alt: float,
                      speed: float) -> OrbitGuidance:
        """Loiter centred on a point, turning right (clockwise), as PX4's Hold does."""
        return OrbitGuidance(Orbit(north, east, self.params["NAV_LOITER_RAD"], 1, alt), speed)
