"""Commands <-> setpoint messages, both ways, with the checks an autopilot applies.

GuidanceCommand -> SET_POSITION_TARGET_LOCAL_NED, frame MAV_FRAME_LOCAL_NED,
type_mask ids.GUIDANCE_TYPE_MASK = 3555 (bits set = ignored: x 1, y 2, vz 32,
ax/ay/az 64/128/256, yaw 1024, yaw rate 2048). Used fields:
    vx = V cos(chi), vy = V sin(chi)    |v| is the airspeed, its direction the course
    z  = -altitude                        NED down
The emulator also accepts type_mask ids.VELOCITY_TYPE_MASK = 2503 (or 3527 with yaw
ignored too), MAVSDK's velocity setpoint: vx, vy as above, vz the sink rate; it decodes
to a VelocityClimb that the autopilot turns into an altitude target by integrating it.
AttitudeCommand -> SET_ATTITUDE_TARGET, type_mask ids.ATTITUDE_TYPE_MASK = 7 (body
rates ignored), q = (w, x, y, z) of the 3-2-1 Euler angles (NED -> body FRD), thrust 0..1.

The emulator's decoders of every setpoint a PX4 fixed-wing reads (decode_local_ned,
decode_attitude_target) add, besides the two above:
    type_mask ids.PATH_TYPE_MASK 3520 (or PATH_ACCEL_TYPE_MASK 3072 with acceleration):
        PathSetpoint, the path through (x, y) tangent to (vx, vy), altitude -z; the
        acceleration's part normal to the velocity is the path's curvature
    type_mask ids.POSITION_TYPE_MASK 3576: PositionSetpoint, a point (x, y, -z)
    SET_ATTITUDE_TARGET type_mask ids.BODY_RATE_TYPE_MASK 128: BodyRateCommand
The force-set bit (512) is ignored in every LOCAL_NED mask, the yaw bit (1024) in the
path and position masks (a fixed-wing does not point its nose away from its track).

Encoders refuse a bad command before it leaves; decoders (the emulator's side) refuse
a bad message. Both raise SetpointRejected, a ConfigError whose `code` names the
check (non_finite, out_of_range, frame, type_mask, quaternion, message_type) and
whose text gives the field and value.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from mavlink_bridge.core import ids
from mavlink_bridge.core.errors import ConfigError
from mavlink_bridge.core.messages import Message
from mavlink_bridge.core.vocabulary import (
    AttitudeCommand,
    BodyRateCommand,
    Command,
    GuidanceCommand,
)
from mavlink_bridge.wire.link import Target

_FLOAT32_SLACK = 1e-3  # float32 fields round a limit value by up to ~4e-6 relative


class SetpointRejected(ConfigError):  # noqa: N818 - the name the API promises
    """A setpoint that must not be flown; `code` is the check, the text the reason."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SetpointLimits:
    """The envelope a setpoint must lie in to be sent or accepted."""

    airspeed_min_mps: float = 0.0
    airspeed_max_mps: float = 60.0
    altitude_min_m: float = -500.0
    altitude_max_m: float = 10000.0
    roll_max_rad: float = math.pi
    """|roll| limit; an autopilot may pass its own bank limit."""
    pitch_max_rad: float = math.pi / 2
    quaternion_norm_tolerance: float = 0.01
    """Accepted | |q| - 1 | of a received quaternion (it is then normalised)."""
    climb_max_mps: float = 10.0
    """|climb rate| limit of a velocity setpoint with vz."""


@dataclass(frozen=True, slots=True)
class VelocityClimb:
    """A received velocity setpoint with a climb rate (type_mask VELOCITY_TYPE_MASK):
    airspeed and course as a GuidanceCommand's, climb rate positive up (m/s)."""

    airspeed_mps: float
    course_rad: float
    climb_mps: float


DEFAULT_LIMITS = SetpointLimits()


def _finite(code_field: str, value: float) -> float:
    if not math.isfinite(value):
        raise SetpointRejected("non_finite", f"{code_field} is {value}, not a finite number")
    return value


def _within(name: str, value: float, low: float, high: float, slack: float = 0.0) -> None:
    if not low - slack <= value <= high + slack:
        raise SetpointRejected("out_of_range", f"{name} {value:.6g} outside [{low:g}, {high:g}]")


def check_guidance(cmd: GuidanceCommand, limits: SetpointLimits = DEFAULT_LIMITS) -> None:
    """Raise SetpointRejected unless the command is finite and inside the limits."""
    for name in ("airspeed_mps", "course_rad", "altitude_m"):
        _finite(name, getattr(cmd, name))
    _within("airspeed_mps", cmd.airspeed_mps, limits.airspeed_min_mps, limits.airspeed_max_mps)
    _within("altitude_m", cmd.altitude_m, limits.altitude_min_m, limits.altitude_max_m)


def check_attitude(cmd: AttitudeCommand, limits: SetpointLimits = DEFAULT_LIMITS) -> None:
    """Raise SetpointRejected unless the command is finite and inside the limits."""
    if not math.isfinite(cmd.roll_rad + cmd.pitch_rad + cmd.yaw_rad + cmd.thrust):
        for name in ("roll_rad", "pitch_rad", "yaw_rad", "thrust"):  # which one
            _finite(name, getattr(cmd, name))
    roll_max, pitch_max = limits.roll_max_rad, limits.pitch_max_rad
    if not (-roll_max <= cmd.roll_rad <= roll_max and -pitch_max <= cmd.pitch_rad <= pitch_max
            and 0.0 <= cmd.thrust <= 1.0):  # all inside: one test; else which one
        _within("roll_rad", cmd.roll_rad, -roll_max, roll_max)
        _within("pitch_rad", cmd.pitch_rad, -pitch_max, pitch_max)
        _within("thrust", cmd.thrust, 0.0, 1.0)


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the 3-2-1 (yaw, pitch, roll) rotation NED -> body."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit quaternion; yaw and roll in (-pi, pi]."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def encode_guidance(
    cmd: GuidanceCommand,
    target: Target,
    *,
    time_boot_ms: int = 0,
    limits: SetpointLimits = DEFAULT_LIMITS,
) -> Message:
    """SET_POSITION_TARGET_LOCAL_NED for a guidance command (see the module docstring)."""
    check_guidance(cmd, limits)
    vx = cmd.airspeed_mps * math.cos(cmd.course_rad)
    vy = cmd.airspeed_mps * math.sin(cmd.course_rad)
    return ids.dialect.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target.system_id, target.component_id, ids.MAV_FRAME_LOCAL_NED,
        ids.GUIDANCE_TYPE_MASK, 0.0, 0.0, -cmd.altitude_m, vx, vy, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def encode_path(
    cmd: GuidanceCommand,
    north_m: float,
    east_m: float,
    target: Target,
    *,
    time_boot_ms: int = 0,
    limits: SetpointLimits = DEFAULT_LIMITS,
) -> Message:
    """SET_POSITION_TARGET_LOCAL_NED, type_mask ids.PATH_TYPE_MASK (position + velocity):
    the straight path through (north_m, east_m) along the commanded course, at the
    commanded altitude. PX4 fixed-wing flies such a path at its trim airspeed
    (FW_AIRSPD_TRIM): the velocity's magnitude (the commanded airspeed here) is not read."""
    check_guidance(cmd, limits)
    _finite("north_m", north_m)
    _finite("east_m", east_m)
    vx = cmd.airspeed_mps * math.cos(cmd.course_rad)
    vy = cmd.airspeed_mps * math.sin(cmd.course_rad)
    return ids.dialect.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target.system_id, target.component_id, ids.MAV_FRAME_LOCAL_NED,
        ids.PATH_TYPE_MASK, north_m, east_m, -cmd.altitude_m, vx, vy, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def decode_guidance(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> GuidanceCommand:
    """The guidance command of a SET_POSITION_TARGET_LOCAL_NED, or SetpointRejected."""
    _check_frame(msg)
    if (msg.type_mask | ids.PT_FORCE_SET) != (ids.GUIDANCE_TYPE_MASK | ids.PT_FORCE_SET):
        raise SetpointRejected(
            "type_mask",
            f"type_mask {msg.type_mask} unsupported; only {ids.GUIDANCE_TYPE_MASK} "
            "(velocity north/east + z used, all else ignored) or "
            f"{ids.VELOCITY_TYPE_MASK} (velocity north/east/down)",
        )
    vx, vy, z = _finite("vx", msg.vx), _finite("vy", msg.vy), _finite("z", msg.z)
    cmd = GuidanceCommand(
        airspeed_mps=math.hypot(vx, vy), course_rad=math.atan2(vy, vx), altitude_m=-z
    )
    _within(
        "airspeed_mps", cmd.airspeed_mps, limits.airspeed_min_mps, limits.airspeed_max_mps,
        _FLOAT32_SLACK,
    )  # fmt: skip
    _within(
        "altitude_m", cmd.altitude_m, limits.altitude_min_m, limits.altitude_max_m, _FLOAT32_SLACK
    )
    return cmd


def encode_attitude(
    cmd: AttitudeCommand,
    target: Target,
    *,
    time_boot_ms: int = 0,
    limits: SetpointLimits = DEFAULT_LIMITS,
) -> Message:
    """SET_ATTITUDE_TARGET for an attitude command (see the module docstring)."""
    check_attitude(cmd, limits)
    q = list(euler_to_quaternion(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad))
    return ids.dialect.MAVLink_set_attitude_target_message(
        time_boot_ms, target.system_id, target.component_id, ids.ATTITUDE_TYPE_MASK, q,
        0.0, 0.0, 0.0, cmd.thrust,
    )  # fmt: skip


ATTITUDE_TARGET_ID = ids.dialect.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_ATTITUDE_TARGET = ids.dialect.MAVLink_set_attitude_target_message
_ATTITUDE_PACKER = (_ATTITUDE_TARGET.unpacker if list(_ATTITUDE_TARGET.ordered_fieldnames) == [
    "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust",
    "target_system", "target_component", "type_mask"] else None)
"""SET_ATTITUDE_TARGET's wire layout as attitude_payload packs it (None if pymavlink's
dialect were to lay it out otherwise: the message is then always built and packed)."""


def attitude_payload(
    cmd: AttitudeCommand,
    target: Target,
    *,
    time_boot_ms: int = 0,
    limits: SetpointLimits = DEFAULT_LIMITS,
) -> bytes | None:
    """The payload of encode_attitude's message as its pack() lays it out (untrimmed),
    without the message: the same checks, the same bytes, for Link.send_payload (the
    one setpoint of every control step). None where the layout is not known."""
    check_attitude(cmd, limits)
    if _ATTITUDE_PACKER is None:
        return None
    w, x, y, z = euler_to_quaternion(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad)
    try:
        return _ATTITUDE_PACKER.pack(time_boot_ms, w, x, y, z, 0.0, 0.0, 0.0, cmd.thrust,
                                     target.system_id, target.component_id,
                                     ids.ATTITUDE_TYPE_MASK)
    except struct.error as exc:  # as Link.send says of a message that does not pack
        raise ConfigError(f"cannot pack {_ATTITUDE_TARGET.__name__}: {exc}") from exc


def decode_attitude(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> AttitudeCommand:
    """The attitude command of a SET_ATTITUDE_TARGET, or SetpointRejected."""
    if msg.type_mask != ids.ATTITUDE_TYPE_MASK:
        raise SetpointRejected(
            "type_mask",
            f"type_mask {msg.type_mask} unsupported; only {ids.ATTITUDE_TYPE_MASK} "
            "(attitude + thrust used, body rates ignored)",
        )
    q = [_finite(f"q[{i}]", v) for i, v in enumerate(msg.q)]
    thrust = _finite("thrust", msg.thrust)
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > limits.quaternion_norm_tolerance:
        raise SetpointRejected("quaternion", f"quaternion norm {norm:.6g} is not 1")
    roll, pitch, yaw = quaternion_to_euler(*(v / norm for v in q))
    _within("thrust", thrust, 0.0, 1.0)
    _within("roll_rad", roll, -limits.roll_max_rad, limits.roll_max_rad, 1e-6)
    _within("pitch_rad", pitch, -limits.pitch_max_rad, limits.pitch_max_rad, 1e-6)
    return AttitudeCommand(roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, thrust=thrust)


def _check_frame(msg: Message) -> None:
    if msg.coordinate_frame != ids.MAV_FRAME_LOCAL_NED:
        raise SetpointRejected(
            "frame",
            f"coordinate_frame {msg.coordinate_frame} unsupported; "
            f"only MAV_FRAME_LOCAL_NED ({ids.MAV_FRAME_LOCAL_NED})",
        )


def is_velocity_climb(msg: Message) -> bool:
    """A SET_POSITION_TARGET_LOCAL_NED with VELOCITY_TYPE_MASK (yaw used or not)."""
    used = ids.PT_FORCE_SET | ids.PT_IGNORE_YAW
    return (msg.type_mask | used) == (ids.VELOCITY_TYPE_MASK | used)


def decode_velocity_climb(msg: Message,
                          limits: SetpointLimits = DEFAULT_LIMITS) -> VelocityClimb:
    """The VelocityClimb of a SET_POSITION_TARGET_LOCAL_NED with VELOCITY_TYPE_MASK."""
    _check_frame(msg)
    if not is_velocity_climb(msg):
        raise SetpointRejected("type_mask", f"type_mask {msg.type_mask} is not "
                               f"{ids.VELOCITY_TYPE_MASK} (velocity north/east/down)")
    vx, vy, vz = _finite("vx", msg.vx), _finite("vy", msg.vy), _finite("vz", msg.vz)
    out = VelocityClimb(math.hypot(vx, vy), math.atan2(vy, vx), -vz)
    _within("airspeed_mps", out.airspeed_mps, limits.airspeed_min_mps,
            limits.airspeed_max_mps, _FLOAT32_SLACK)
    _within("climb_mps", out.climb_mps, -limits.climb_max_mps, limits.climb_max_mps,
            _FLOAT32_SLACK)
    return out


def decode_setpoint(msg: Message,
                    limits: SetpointLimits = DEFAULT_LIMITS) -> Command | VelocityClimb:
    """Either decoder, chosen by the message type (and a velocity setpoint with vz);
    other types are refused."""
    kind = msg.get_type()
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        if is_velocity_climb(msg):
            return decode_velocity_climb(msg, limits)
        return decode_guidance(msg, limits)
    if kind == "SET_ATTITUDE_TARGET":
        return decode_attitude(msg, limits)
    raise SetpointRejected("message_type", f"{kind} is not a supported setpoint message")


def encode_setpoint(
    cmd: Command, target: Target, *, time_boot_ms: int = 0, limits: SetpointLimits = DEFAULT_LIMITS
) -> Message:
    """Either encoder, chosen by the command type."""
    if isinstance(cmd, GuidanceCommand):
        return encode_guidance(cmd, target, time_boot_ms=time_boot_ms, limits=limits)
    if isinstance(cmd, AttitudeCommand):
        return encode_attitude(cmd, target, time_boot_ms=time_boot_ms, limits=limits)
    raise SetpointRejected("message_type", f"{type(cmd).__name__} is not a command")


MIN_PATH_SPEED_MPS = 0.1
"""A path setpoint's horizontal velocity must be at least this long to give a direction."""


@dataclass(frozen=True, slots=True)
class PathSetpoint:
    """A received position + velocity setpoint: the path through (north_m, east_m)
    tangent to (vn_mps, ve_mps) at altitude_m (positive up); an_mps2, ae_mps2 the
    horizontal acceleration (0 when not given). The velocity's length is not a speed
    the vehicle flies: only its direction is used."""

    north_m: float
    east_m: float
    altitude_m: float
    vn_mps: float
    ve_mps: float
    an_mps2: float = 0.0
    ae_mps2: float = 0.0

    @property
    def course_rad(self) -> float:
        return math.atan2(self.ve_mps, self.vn_mps)

    @property
    def curvature_per_m(self) -> float:
        """Signed curvature a_n / |v|^2 (1/m) of the acceleration's part normal to the
        velocity; positive turns right (clockwise seen from above)."""
        speed2 = self.vn_mps**2 + self.ve_mps**2
        cross = self.vn_mps * self.ae_mps2 - self.ve_mps * self.an_mps2
        return cross / (speed2 * math.sqrt(speed2))


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """A received position-only setpoint: a point (NED north, east; altitude up, m)."""

    north_m: float
    east_m: float
    altitude_m: float


LocalSetpoint = GuidanceCommand | VelocityClimb | PathSetpoint | PositionSetpoint


def _mask(msg: Message) -> int:
    return int(msg.type_mask) & ~ids.PT_FORCE_SET


def _position_mask(msg: Message) -> int:
    """The mask of a position setpoint with the yaw bit set: a fixed-wing ignores the
    yaw of a position or path setpoint (MAVSDK sends it used: 2496, 2552)."""
    return _mask(msg) | ids.PT_IGNORE_YAW


def decode_path(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> PathSetpoint:
    """The PathSetpoint of a SET_POSITION_TARGET_LOCAL_NED with PATH_TYPE_MASK (3520) or
    PATH_ACCEL_TYPE_MASK (3072), or SetpointRejected."""
    _check_frame(msg)
    mask = _position_mask(msg)
    if mask not in (ids.PATH_TYPE_MASK, ids.PATH_ACCEL_TYPE_MASK):
        raise SetpointRejected("type_mask", f"type_mask {msg.type_mask} is not "
                               f"{ids.PATH_TYPE_MASK} or {ids.PATH_ACCEL_TYPE_MASK} (path)")
    x, y, z = _finite("x", msg.x), _finite("y", msg.y), _finite("z", msg.z)
    vx, vy = _finite("vx", msg.vx), _finite("vy", msg.vy)
    _finite("vz", msg.vz)
    ax = ay = 0.0
    if mask == ids.PATH_ACCEL_TYPE_MASK:
        ax, ay = _finite("afx", msg.afx), _finite("afy", msg.afy)
        _finite("afz", msg.afz)
    if math.hypot(vx, vy) < MIN_PATH_SPEED_MPS:
        raise SetpointRejected("out_of_range", f"path velocity ({vx:.3g}, {vy:.3g}) m/s is "
                               f"shorter than {MIN_PATH_SPEED_MPS} m/s: no direction")
    _within("altitude_m", -z, limits.altitude_min_m, limits.altitude_max_m, _FLOAT32_SLACK)
    return PathSetpoint(x, y, -z, vx, vy, ax, ay)


def decode_position(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> PositionSetpoint:
    """The PositionSetpoint of a SET_POSITION_TARGET_LOCAL_NED with POSITION_TYPE_MASK."""
    _check_frame(msg)
    if _position_mask(msg) != ids.POSITION_TYPE_MASK:
        raise SetpointRejected("type_mask", f"type_mask {msg.type_mask} is not "
                               f"{ids.POSITION_TYPE_MASK} (position only)")
    x, y, z = _finite("x", msg.x), _finite("y", msg.y), _finite("z", msg.z)
    _within("altitude_m", -z, limits.altitude_min_m, limits.altitude_max_m, _FLOAT32_SLACK)
    return PositionSetpoint(x, y, -z)


def decode_local_ned(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> LocalSetpoint:
    """Any SET_POSITION_TARGET_LOCAL_NED the emulator reads, by type_mask: 3555 ->
    GuidanceCommand, 2503/3527 -> VelocityClimb, 3520/3072 -> PathSetpoint, 3576 ->
    PositionSetpoint; other masks are refused (code type_mask)."""
    _check_frame(msg)
    if _position_mask(msg) in (ids.PATH_TYPE_MASK, ids.PATH_ACCEL_TYPE_MASK):
        return decode_path(msg, limits)
    if _position_mask(msg) == ids.POSITION_TYPE_MASK:
        return decode_position(msg, limits)
    if is_velocity_climb(msg):
        return decode_velocity_climb(msg, limits)
    if _mask(msg) == ids.GUIDANCE_TYPE_MASK:
        return decode_guidance(msg, limits)
    raise SetpointRejected(
        "type_mask",
        f"type_mask {msg.type_mask} unsupported; only {ids.GUIDANCE_TYPE_MASK}, "
        f"{ids.VELOCITY_TYPE_MASK}, {ids.PATH_TYPE_MASK}, {ids.PATH_ACCEL_TYPE_MASK}, "
        f"{ids.POSITION_TYPE_MASK}",
    )


def decode_body_rate(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS) -> BodyRateCommand:
    """The BodyRateCommand of a SET_ATTITUDE_TARGET with BODY_RATE_TYPE_MASK (128)."""
    del limits
    if msg.type_mask != ids.BODY_RATE_TYPE_MASK:
        raise SetpointRejected("type_mask", f"type_mask {msg.type_mask} is not "
                               f"{ids.BODY_RATE_TYPE_MASK} (body rates + thrust)")
    p = _finite("body_roll_rate", msg.body_roll_rate)
    q = _finite("body_pitch_rate", msg.body_pitch_rate)
    r = _finite("body_yaw_rate", msg.body_yaw_rate)
    thrust = _finite("thrust", msg.thrust)
    _within("thrust", thrust, 0.0, 1.0)
    for name, value in (("body_roll_rate", p), ("body_pitch_rate", q), ("body_yaw_rate", r)):
        _within(name, value, -2 * math.pi, 2 * math.pi)
    return BodyRateCommand(p, q, r, thrust)


def decode_attitude_target(msg: Message, limits: SetpointLimits = DEFAULT_LIMITS
                           ) -> AttitudeCommand | BodyRateCommand:
    """SET_ATTITUDE_TARGET with type_mask 7 (attitude) or 128 (body rates)."""
    if msg.type_mask == ids.BODY_RATE_TYPE_MASK:
        return decode_body_rate(msg, limits)
    if msg.type_mask != ids.ATTITUDE_TYPE_MASK:
        raise SetpointRejected(
            "type_mask", f"type_mask {msg.type_mask} unsupported; only "
            f"{ids.ATTITUDE_TYPE_MASK} (attitude + thrust) or {ids.BODY_RATE_TYPE_MASK} "
            "(body rates + thrust)")
    return decode_attitude(msg, limits)
