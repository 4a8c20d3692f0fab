"""Telemetry messages <-> VehicleState: the one place MAVLink units are converted.

Decoding (companion side): feed every received message to TelemetryDecoder.update();
it returns a new VehicleState exactly when a new LOCAL_POSITION_NED arrives (the
control tick), stamped with that message's time_boot_ms in seconds, and combined with
the latest ATTITUDE, VFR_HUD (airspeed) and WIND_COV (wind; NaN until one arrives).
An airspeed older than AIRSPEED_MAX_AGE_S of vehicle time is reported as NaN (counted in
`stale_airspeed`): a law that reads it every sample then falls back to the ground speed
instead of flying on a frozen value.
Until the first ATTITUDE it returns None (a state without attitude is not flyable).
A link that reorders (a radio retrying, a jittering delay) can deliver a tick older than
one already taken: such a LOCAL_POSITION_NED or ATTITUDE is dropped and counted in
`reordered`, so the clock of the states handed out never runs backwards. A jump back of
more than RESTART_BACKWARDS_S is a restarted vehicle clock, taken as the new time.
HEARTBEAT gives VehicleStatus (the mode in its firmware's names, armed, system status,
heartbeat age).

Encoding (emulator side): telemetry_messages(state, origin) gives the same messages
in MAVLink units, LOCAL_POSITION_NED last so that a decoder ticks with fresh attitude.
Units: degE7 (lat/lon), mm (altitudes), cm/s (GLOBAL_POSITION_INT velocities), cdeg
(heading), ms (time_boot_ms), % (throttle); everything else SI and radians.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from mavlink_bridge.core import geo, ids
from mavlink_bridge.core.errors import ConfigError
from mavlink_bridge.core.geo import FLAT_EARTH_RADIUS_M, GeoOrigin
from mavlink_bridge.core.messages import Message
from mavlink_bridge.core.vocabulary import NAN, VehicleState
from mavlink_bridge.dialects import autopilots, px4
from mavlink_bridge.dialects.commands import CommandResult, send_command
from mavlink_bridge.wire.link import DEFAULT_TARGET, Link, Target

EARTH_RADIUS_M = FLAT_EARTH_RADIUS_M
"""The emulator's flat earth (mavlink_bridge.core.geo, projection "flat")."""
AIRSPEED_MAX_AGE_S = 1.0
"""VFR_HUD carries no timestamp: its age is measured in position ticks' vehicle time."""
_UINT16_MAX = 65535
DECODED_TYPES = frozenset(ids.TELEMETRY_MESSAGES)
"""The message types TelemetryDecoder.update() takes (others it returns None for)."""
RESTART_BACKWARDS_S = 10.0
"""A time_boot_ms this far behind the last one is a reboot, not a reordered frame."""


def _older(ms: int, last_ms: int | None) -> bool:
    """ms is behind last_ms by a reordering (not by a restart of the vehicle's clock)."""
    return last_ms is not None and last_ms - RESTART_BACKWARDS_S * 1000.0 <= ms < last_ms


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI units; heading NaN when the autopilot does not know it."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    relative_alt_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What the vehicle's HEARTBEAT says, and how old the last one is (wall clock)."""

    heartbeat_age_s: float
    mode: str
    armed: bool
    system_status: int
    custom_mode: int
    base_mode: int
    mav_type: int
    autopilot: int
    system_id: int
    component_id: int


def time_boot_ms(time_s: float) -> int:
    """A vehicle time in seconds as a MAVLink time_boot_ms (uint32, wraps after 49 days)."""
    return round(max(time_s, 0.0) * 1000.0) & 0xFFFFFFFF


def ned_to_geodetic(north_m: float, east_m: float, down_m: float, origin: GeoOrigin) -> tuple:
    """(lat_deg, lon_deg, alt_msl_m) of a local NED point, in the origin's projection
    (mavlink_bridge.core.geo: fw-sim gives its origin the projection of the firmware it plays,
    so its GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION map to local NED as that
    firmware's do). The controllers fly LOCAL_POSITION_NED: no tracking figure depends
    on it."""
    return geo.ned_to_geodetic(north_m, east_m, down_m, origin, origin.projection)


def origin_from_message(msg: Message, projection: str = "flat") -> GeoOrigin:
    """The local frame's origin from a HOME_POSITION or GPS_GLOBAL_ORIGIN message
    (lat/lon degE7, altitude mm AMSL): what a geographic trajectory is localized about.

    ConfigError for another message, or for a position off the earth.
    """
    kind = msg.get_type()
    if kind not in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
        raise ConfigError(f"origin: expected HOME_POSITION or GPS_GLOBAL_ORIGIN, got {kind}")
    lat, lon, alt = msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
    if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
        raise ConfigError(f"origin: {kind} at lat {lat}, lon {lon} is off the earth")
    return GeoOrigin(lat, lon, alt, projection)


def _heading_cdeg(yaw_rad: float) -> int:
    return round(math.degrees(yaw_rad) * 100.0) % 36000


def _clamp_int(value: float, low: int, high: int) -> int:
    return max(low, min(high, round(value)))


def attitude_message(state: VehicleState) -> Message:
    return ids.dialect.MAVLink_attitude_message(
        time_boot_ms(state.time_s), state.roll_rad, state.pitch_rad, state.yaw_rad,
        state.p_radps, state.q_radps, state.r_radps,
    )  # fmt: skip


def local_position_message(state: VehicleState) -> Message:
    return ids.dialect.MAVLink_local_position_ned_message(
        time_boot_ms(state.time_s), state.north_m, state.east_m, state.down_m,
        state.vn_mps, state.ve_mps, state.vd_mps,
    )  # fmt: skip


def global_position_message(state: VehicleState, origin: GeoOrigin) -> Message:
    lat, lon, alt = ned_to_geodetic(state.north_m, state.east_m, state.down_m, origin)
    return ids.dialect.MAVLink_global_position_int_message(
        time_boot_ms(state.time_s),
        _clamp_int(lat * 1e7, -900000000, 900000000),
        _clamp_int(lon * 1e7, -1800000000, 1800000000),
        _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
        _clamp_int(-state.down_m * 1000.0, -(2**31), 2**31 - 1),
        _clamp_int(state.vn_mps * 100.0, -32768, 32767),
        _clamp_int(state.ve_mps * 100.0, -32768, 32767),
        _clamp_int(state.vd_mps * 100.0, -32768, 32767),
        _heading_cdeg(state.yaw_rad),
    )


def vfr_hud_message(state: VehicleState, origin: GeoOrigin, throttle: float) -> Message:
    """VFR_HUD; throttle is 0..1 (sent as %), heading in whole degrees 0..359."""
    return ids.dialect.MAVLink_vfr_hud_message(
        state.airspeed_mps, state.groundspeed_mps, _heading_cdeg(state.yaw_rad) // 100,
        _clamp_int(throttle * 100.0, 0, 100), origin.alt_msl_m - state.down_m, -state.vd_mps,
    )  # fmt: skip


def wind_message(state: VehicleState, origin: GeoOrigin) -> Message:
    """WIND_COV with the wind NED vector (variances and accuracies 0 = unknown)."""
    return ids.dialect.MAVLink_wind_cov_message(
        int(max(state.time_s, 0.0) * 1e6), state.wind_n_mps, state.wind_e_mps, state.wind_d_mps,
        0.0, 0.0, origin.alt_msl_m - state.down_m, 0.0, 0.0,
    )  # fmt: skip


def telemetry_messages(
    state: VehicleState, origin: GeoOrigin = GeoOrigin(), throttle: float = 0.0
) -> list[Message]:
    """ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD, WIND_COV (if wind is known), then
    LOCAL_POSITION_NED: one control tick of telemetry, in the order to send it."""
    msgs = [
        attitude_message(state),
        global_position_message(state, origin),
        vfr_hud_message(state, origin, throttle),
    ]
    if math.isfinite(state.wind_n_mps) and math.isfinite(state.wind_e_mps):
        msgs.append(wind_message(state, origin))
    msgs.append(local_position_message(state))
    return msgs


def _finite(*values: float) -> bool:
    """All finite: a NaN or an infinity makes the sum NaN or infinite (the fields are
    float32, whose sums cannot overflow a double)."""
    return math.isfinite(sum(values))


def _is_vehicle_heartbeat(msg: Message) -> bool:
    return msg.type not in (ids.MAV_TYPE_GCS, ids.MAV_TYPE_ONBOARD_CONTROLLER) and (
        msg.autopilot != ids.MAV_AUTOPILOT_INVALID
    )


class TelemetryDecoder:
    """Keeps the latest telemetry of one vehicle and builds VehicleState from it.

    With system_id (and component_id) None it locks onto the first vehicle HEARTBEAT
    (not a GCS, not an onboard computer) and from then on ignores other sources.
    """

    def __init__(self, system_id: int | None = None, component_id: int | None = None) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.state: VehicleState | None = None
        self.global_position: GlobalPosition | None = None
        self.airspeed_mps = NAN
        self.throttle = NAN
        """Last VFR_HUD throttle, 0..1."""
        self.ticks = self.duplicates = self.ignored = self.waiting_for_attitude = 0
        self.stale_airspeed = 0
        """Ticks whose state got NaN airspeed because the last VFR_HUD was too old."""
        self.non_finite = 0
        """LOCAL_POSITION_NED and ATTITUDE refused for a NaN or infinite field."""
        self.reordered = 0
        """LOCAL_POSITION_NED and ATTITUDE older than one already taken (not used)."""
        self._airspeed_at_s: float | None = None  # tick time current when VFR_HUD came
        self._attitude: Message | None = None
        self._wind = (NAN, NAN, NAN)
        self._heartbeat: Message | None = None
        self._heartbeat_at = 0.0
        self._last_lpn_ms: int | None = None

    def _accepts(self, msg: Message, kind: str) -> bool:
        if self.system_id is None:
            if kind == "HEARTBEAT" and _is_vehicle_heartbeat(msg):
                self.system_id, self.component_id = msg.get_srcSystem(), msg.get_srcComponent()
            return True
        return msg.get_srcSystem() == self.system_id and (
            self.component_id is None or msg.get_srcComponent() == self.component_id)

    def update(self, msg: Message, kind: str = "") -> VehicleState | None:
        """Take one message; a new VehicleState when it is a new LOCAL_POSITION_NED.
        `kind` is msg.get_type() when the caller has it."""
        kind = kind or msg.get_type()
        if kind not in DECODED_TYPES:
            return None
        if not self._accepts(msg, kind):
            self.ignored += 1
            return None
        if kind == "LOCAL_POSITION_NED":
            return self._tick(msg)
        if kind == "ATTITUDE":
            att = self._attitude
            if att is not None and _older(msg.time_boot_ms, att.time_boot_ms):
                self.reordered += 1
            elif _finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed,
                       msg.yawspeed):
                self._attitude = msg
            else:
                self.non_finite += 1
        elif kind == "VFR_HUD":
            self.airspeed_mps, self.throttle = float(msg.airspeed), msg.throttle / 100.0
            self._airspeed_at_s = (None if self._last_lpn_ms is None
                                   else self._last_lpn_ms / 1000.0)
        elif kind == "WIND_COV":
            self._wind = (float(msg.wind_x), float(msg.wind_y), float(msg.wind_z))
        elif kind == "GLOBAL_POSITION_INT":
            self.global_position = self._global(msg)
        elif kind == "HEARTBEAT" and _is_vehicle_heartbeat(msg):
            self._heartbeat, self._heartbeat_at = msg, time.monotonic()
        return None

    def _tick(self, lpn: Message) -> VehicleState | None:
        if lpn.time_boot_ms == self._last_lpn_ms:
            self.duplicates += 1
            return None
        if _older(lpn.time_boot_ms, self._last_lpn_ms):
            self.reordered += 1
            return None
        if not _finite(lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz):
            self.non_finite += 1  # never a state a controller would fly
            return None
        att = self._attitude
        if att is None:
            self.waiting_for_attitude += 1
            return None
        self._last_lpn_ms = lpn.time_boot_ms
        self.ticks += 1
        now_s = lpn.time_boot_ms / 1000.0
        airspeed = self.airspeed_mps
        if self._airspeed_at_s is None and math.isfinite(airspeed):
            self._airspeed_at_s = now_s  # came before the first tick: fresh now
        if self._airspeed_at_s is not None and now_s - self._airspeed_at_s > AIRSPEED_MAX_AGE_S:
            airspeed = NAN
            self.stale_airspeed += 1
        self.state = VehicleState(
            time_s=now_s,
            north_m=lpn.x, east_m=lpn.y, down_m=lpn.z,
            vn_mps=lpn.vx, ve_mps=lpn.vy, vd_mps=lpn.vz,
            roll_rad=att.roll, pitch_rad=att.pitch, yaw_rad=att.yaw,
            p_radps=att.rollspeed, q_radps=att.pitchspeed, r_radps=att.yawspeed,
            airspeed_mps=airspeed,
            wind_n_mps=self._wind[0], wind_e_mps=self._wind[1], wind_d_mps=self._wind[2],
        )  # fmt: skip
        return self.state

    @staticmethod
    def _global(msg: Message) -> GlobalPosition:
        heading = NAN if msg.hdg == _UINT16_MAX else math.radians(msg.hdg / 100.0)
        return GlobalPosition(
            time_s=msg.time_boot_ms / 1000.0,
            lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7,
            alt_msl_m=msg.alt / 1000.0, relative_alt_m=msg.relative_alt / 1000.0,
            vn_mps=msg.vx / 100.0, ve_mps=msg.vy / 100.0, vd_mps=msg.vz / 100.0,
            heading_rad=heading,
        )  # fmt: skip

    def status(self, now_s: float | None = None) -> VehicleStatus | None:
        """The vehicle's last HEARTBEAT as a VehicleStatus; None before the first one.

        now_s is a time.monotonic() reading (default: now).
        """
        hb = self._heartbeat
        if hb is None:
            return None
        now = time.monotonic() if now_s is None else now_s
        return VehicleStatus(
            heartbeat_age_s=now - self._heartbeat_at,
            mode=autopilots.decode_mode(hb.autopilot, hb.custom_mode),
            armed=px4.is_armed(hb.base_mode),
            system_status=hb.system_status,
            custom_mode=hb.custom_mode,
            base_mode=hb.base_mode,
            mav_type=hb.type,
            autopilot=hb.autopilot,
            system_id=hb.get_srcSystem(),
            component_id=hb.get_srcComponent(),
        )


def request_streams(
    link: Link,
    rates_hz: dict[str, float],
    *,
    target: Target = DEFAULT_TARGET,
    attempts: int = 3,
    ack_timeout_s: float = 0.5,
) -> dict[str, CommandResult]:
    """Ask for message rates with MAV_CMD_SET_MESSAGE_INTERVAL, one command per message.

    rates_hz maps a message NAME to Hz; 0 stops that message. Returns each ACK.
    """
    requests: dict[str, tuple[int, float]] = {}
    for name, hz in rates_hz.items():
        if not (isinstance(hz, (int, float)) and math.isfinite(hz) and hz >= 0):
            raise ConfigError(f"rate of {name} is {hz!r} Hz; must be a number >= 0")
        requests[name] = (ids.message_id(name), -1.0 if hz == 0 else 1e6 / hz)
    return {
        name: send_command(
            link,
            target,
            ids.MAV_CMD_SET_MESSAGE_INTERVAL,
            params,
            attempts=attempts,
            ack_timeout_s=ack_timeout_s,
        )
        for name, params in requests.items()
    }
