"""mavlink_bridge.dialects.setpoints: encode -> MAVLink 2 bytes -> decode, and every refusal."""

from __future__ import annotations

import math
import random

import pytest

from mavlink_bridge.core import ids
from mavlink_bridge.core.errors import ConfigError
from mavlink_bridge.core.vocabulary import AttitudeCommand, GuidanceCommand, wrap_pi
from mavlink_bridge.dialects import setpoints
from mavlink_bridge.dialects.setpoints import SetpointLimits, SetpointRejected
from mavlink_bridge.wire.link import Target


def over_the_wire(msg):
    """Pack with one MAVLink 2 endpoint, parse with another (float32 rounding included)."""
    frame = msg.pack(ids.dialect.MAVLink(None, srcSystem=1, srcComponent=191))
    parsed = ids.dialect.MAVLink(None).parse_buffer(frame)
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


@pytest.mark.parametrize("course", [0.0, 0.7, math.pi / 2, 2.5, -math.pi, -2.0, -0.3, 7.0])
def test_guidance_round_trip(course):
    cmd = GuidanceCommand(airspeed_mps=24.7, course_rad=course, altitude_m=120.0)
    msg = over_the_wire(setpoints.encode_guidance(cmd, Target(1, 1), time_boot_ms=1234))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.coordinate_frame, msg.type_mask) == (ids.MAV_FRAME_LOCAL_NED, 3555)
    assert (msg.target_system, msg.target_component, msg.time_boot_ms) == (1, 1, 1234)
    assert msg.vx == pytest.approx(24.7 * math.cos(course), abs=1e-5)
    assert msg.vy == pytest.approx(24.7 * math.sin(course), abs=1e-5)
    assert msg.z == -120.0
    back = setpoints.decode_guidance(msg)
    assert abs(back.airspeed_mps - 24.7) < 1e-5
    assert abs(wrap_pi(back.course_rad - course)) < 1e-6
    assert back.altitude_m == 120.0


def test_guidance_type_mask_is_documented_value():
    used = ids.PT_IGNORE_Z | ids.PT_IGNORE_VX | ids.PT_IGNORE_VY
    assert ids.GUIDANCE_TYPE_MASK == 3555
    assert ids.GUIDANCE_TYPE_MASK & used == 0  # z, vx, vy used
    assert ids.GUIDANCE_TYPE_MASK | used | ids.PT_FORCE_SET == 4095  # everything else ignored


def test_guidance_force_bit_alone_is_accepted():
    msg = setpoints.encode_guidance(GuidanceCommand(20.0, 1.0, 50.0), Target())
    msg.type_mask |= ids.PT_FORCE_SET
    assert setpoints.decode_guidance(over_the_wire(msg)).airspeed_mps == pytest.approx(20.0)


def test_attitude_round_trip_random():
    rng = random.Random(2023)
    worst = 0.0
    for _ in range(300):
        cmd = AttitudeCommand(
            roll_rad=rng.uniform(-3.1, 3.1),
            pitch_rad=rng.uniform(-1.4, 1.4),
            yaw_rad=rng.uniform(-math.pi, math.pi),
            thrust=rng.uniform(0.0, 1.0),
        )
        msg = over_the_wire(setpoints.encode_attitude(cmd, Target()))
        assert msg.type_mask == ids.ATTITUDE_TYPE_MASK == 7
        back = setpoints.decode_attitude(msg)
        for a, b in ((back.roll_rad, cmd.roll_rad), (back.pitch_rad, cmd.pitch_rad),
                     (back.yaw_rad, cmd.yaw_rad)):  # fmt: skip
            worst = max(worst, abs(wrap_pi(a - b)))
        assert abs(back.thrust - cmd.thrust) < 1e-6
    assert worst < 2e-5, worst


def test_quaternion_known_values():
    q = setpoints.euler_to_quaternion(math.pi / 2, 0.0, 0.0)
    assert q == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
    q = setpoints.euler_to_quaternion(0.0, 0.0, math.pi)
    assert q == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-12)
    assert setpoints.quaternion_to_euler(*setpoints.euler_to_quaternion(0.1, 0.2, 0.3)) == (
        pytest.approx((0.1, 0.2, 0.3))
    )


ENCODE_REFUSALS = [
    (GuidanceCommand(math.nan, 0.0, 100.0), "non_finite", "airspeed_mps"),
    (GuidanceCommand(20.0, math.inf, 100.0), "non_finite", "course_rad"),
    (GuidanceCommand(61.0, 0.0, 100.0), "out_of_range", "airspeed_mps"),
    (GuidanceCommand(-1.0, 0.0, 100.0), "out_of_range", "airspeed_mps"),
    (GuidanceCommand(20.0, 0.0, 20000.0), "out_of_range", "altitude_m"),
    (AttitudeCommand(0.0, 0.0, 0.0, 1.2), "out_of_range", "thrust"),
    (AttitudeCommand(0.0, 0.0, 0.0, -0.1), "out_of_range", "thrust"),
    (AttitudeCommand(3.5, 0.0, 0.0, 0.5), "out_of_range", "roll_rad"),
    (AttitudeCommand(0.0, 1.6, 0.0, 0.5), "out_of_range", "pitch_rad"),
    (AttitudeCommand(0.0, 0.0, math.nan, 0.5), "non_finite", "yaw_rad"),
]


@pytest.mark.parametrize(("cmd", "code", "field"), ENCODE_REFUSALS)
def test_encoder_refuses_bad_commands(cmd, code, field):
    with pytest.raises(SetpointRejected) as err:
        setpoints.encode_setpoint(cmd, Target())
    assert err.value.code == code and field in err.value.reason
    assert isinstance(err.value, ConfigError)


def guidance_msg(**changes):
    msg = setpoints.encode_guidance(GuidanceCommand(20.0, 0.3, 100.0), Target())
    for key, value in changes.items():
        setattr(msg, key, value)
    return over_the_wire(msg)


def attitude_msg(**changes):
    msg = setpoints.encode_attitude(AttitudeCommand(0.1, 0.0, 0.0, 0.5), Target())
    for key, value in changes.items():
        setattr(msg, key, value)
    return over_the_wire(msg)


DECODE_REFUSALS = [
    (lambda: guidance_msg(coordinate_frame=8), "frame", "coordinate_frame 8"),
    (lambda: guidance_msg(type_mask=0), "type_mask", "type_mask 0"),
    (lambda: guidance_msg(type_mask=3555 & ~ids.PT_IGNORE_X), "type_mask", "3554"),
    (lambda: guidance_msg(vx=math.nan), "non_finite", "vx"),
    (lambda: guidance_msg(z=math.inf), "non_finite", "z"),
    (lambda: guidance_msg(vx=70.0), "out_of_range", "airspeed_mps"),
    (lambda: attitude_msg(type_mask=0), "type_mask", "type_mask 0"),
    (lambda: attitude_msg(type_mask=7 | ids.AT_IGNORE_ATTITUDE), "type_mask", "135"),
    (lambda: attitude_msg(q=[2.0, 0.0, 0.0, 0.0]), "quaternion", "norm 2"),
    (lambda: attitude_msg(q=[math.nan, 0.0, 0.0, 1.0]), "non_finite", "q[0]"),
    (lambda: attitude_msg(thrust=1.5), "out_of_range", "thrust"),
    (lambda: attitude_msg(thrust=math.nan), "non_finite", "thrust"),
    (lambda: ids.dialect.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3), "message_type", "HEARTBEAT"),
]


@pytest.mark.parametrize(("make", "code", "text"), DECODE_REFUSALS)
def test_decoder_refuses_bad_messages(make, code, text):
    with pytest.raises(SetpointRejected) as err:
        setpoints.decode_setpoint(make())
    assert err.value.code == code
    assert text in str(err.value)


def test_decoder_limits_are_parameters():
    tight = SetpointLimits(airspeed_max_mps=30.0, roll_max_rad=math.radians(45))
    msg = over_the_wire(setpoints.encode_guidance(GuidanceCommand(35.0, 0.0, 100.0), Target()))
    assert setpoints.decode_guidance(msg).airspeed_mps == pytest.approx(35.0)
    with pytest.raises(SetpointRejected, match="airspeed_mps 35 outside"):
        setpoints.decode_guidance(msg, tight)
    att = over_the_wire(setpoints.encode_attitude(AttitudeCommand(0.9, 0.0, 0.0, 0.5), Target()))
    with pytest.raises(SetpointRejected, match="roll_rad"):
        setpoints.decode_attitude(att, tight)
    edge = over_the_wire(setpoints.encode_guidance(GuidanceCommand(60.0, 0.77, 100.0), Target()))
    assert setpoints.decode_guidance(edge).airspeed_mps == pytest.approx(60.0)


def _velocity_ned(vx: float, vy: float, vz: float, mask: int = ids.VELOCITY_TYPE_MASK):
    """What MAVSDK's Offboard.set_velocity_ned sends."""
    return ids.dialect.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, ids.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, 0.0, vx, vy, vz,
        0.0, 0.0, 0.0, 0.3, 0.0)


@pytest.mark.parametrize("mask", [2503, 2503 | ids.PT_IGNORE_YAW, 2503 | ids.PT_FORCE_SET])
def test_velocity_with_climb_decodes_to_airspeed_course_and_climb(mask):
    assert ids.VELOCITY_TYPE_MASK == 2503
    got = setpoints.decode_setpoint(_velocity_ned(20.0, 20.0, -1.5, mask))
    assert isinstance(got, setpoints.VelocityClimb)
    assert got.airspeed_mps == pytest.approx(math.hypot(20.0, 20.0))
    assert got.course_rad == pytest.approx(math.pi / 4)
    assert got.climb_mps == pytest.approx(1.5)  # vz is down: -1.5 climbs


@pytest.mark.parametrize(("vz", "code"), [(float("nan"), "non_finite"),
                                          (-12.0, "out_of_range"), (10.5, "out_of_range")])
def test_velocity_with_climb_refuses_bad_climb(vz, code):
    with pytest.raises(SetpointRejected) as info:
        setpoints.decode_setpoint(_velocity_ned(25.0, 0.0, vz))
    assert info.value.code == code
    assert ("vz" if code == "non_finite" else "climb_mps") in str(info.value)


def test_other_velocity_masks_stay_refused():
    with pytest.raises(SetpointRejected) as info:  # position + velocity (MAVSDK's pv)
        setpoints.decode_setpoint(_velocity_ned(25.0, 0.0, 0.0, mask=2496))
    assert info.value.code == "type_mask" and "2503" in str(info.value)


def test_attitude_payload_frames_byte_for_byte_as_pymavlink_packs_encode_attitude():
    """The setpoint packed from values (the companion's every step) against pymavlink's
    pack of encode_attitude's message: random commands, ids, sequence numbers, times."""
    from mavlink_bridge.wire.framing import frame_v2

    rng = random.Random(28)
    for k in range(2000):
        cmd = AttitudeCommand(rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5),
                              rng.uniform(-10.0, 10.0), rng.choice([0.0, 1.0, rng.random()]))
        target = Target(rng.randrange(256), rng.randrange(256))
        t_ms, seq = rng.randrange(2**32), rng.randrange(256)
        system, component = rng.randrange(1, 256), rng.randrange(1, 256)
        mav = ids.dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.seq = seq
        want = bytes(setpoints.encode_attitude(cmd, target, time_boot_ms=t_ms).pack(mav))
        payload = setpoints.attitude_payload(cmd, target, time_boot_ms=t_ms)
        assert payload is not None
        assert frame_v2(setpoints.ATTITUDE_TARGET_ID, payload, seq, system, component) == want, k


@pytest.mark.parametrize("cmd", [AttitudeCommand(math.nan, 0.0, 0.0, 0.5),
                                 AttitudeCommand(0.0, 0.0, math.inf, 0.5),
                                 AttitudeCommand(0.0, 2.0, 0.0, 0.5),
                                 AttitudeCommand(0.0, 0.0, 0.0, 1.01)])
def test_attitude_payload_refuses_what_encode_attitude_refuses(cmd):
    with pytest.raises(SetpointRejected) as packed:
        setpoints.attitude_payload(cmd, Target())
    with pytest.raises(SetpointRejected) as built:
        setpoints.encode_attitude(cmd, Target())
    assert (packed.value.code, packed.value.reason) == (built.value.code, built.value.reason)
    with pytest.raises(ConfigError, match="cannot pack"):
        setpoints.attitude_payload(AttitudeCommand(0.1, 0.0, 0.0, 0.5), Target(),
                                   time_boot_ms=2**32)
