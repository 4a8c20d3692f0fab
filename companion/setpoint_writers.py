"""Guidance command -> the setpoint messages one autopilot dialect really flies.

The flight loop's controllers speak the paper's guidance interface (airspeed, course,
altitude). A writer turns each command into what the chosen firmware accepts
(shared/reference/AUTOPILOTS.md) and sends it:

    attitude  SET_ATTITUDE_TARGET mask 7 (PX4 OFFBOARD, ArduPlane GUIDED): the
              companion closes course -> roll, altitude -> pitch, airspeed -> thrust
              (AttitudeLoop); one message per sample
    path      SET_POSITION_TARGET_LOCAL_NED position + velocity (PX4): the straight path
              through the vehicle's position along the commanded course, at the
              commanded altitude; PX4 flies it at its trim airspeed (the airspeed
              command is not flown)
    guided    COMMAND_INT GUIDED_CHANGE_HEADING / _SPEED / _ALTITUDE (ArduPlane): the
              autopilot keeps its inner loops; each axis is sent when its command moves
              by more than its deadband, and at least every `refresh_s` of vehicle time
    velocity  SET_POSITION_TARGET_LOCAL_NED 3555 with |v| the airspeed: the emulator's
              extension (fw-sim --guidance-extension) only; no firmware flies it

`hold(state)` is what keeps the vehicle doing what it does while the mode is being
taken (PX4 needs a fresh setpoint before it accepts OFFBOARD; ArduPlane drops setpoints
outside GUIDED, so there GUIDED is taken first: AutopilotProfile.setpoints_before_mode).
Encoders refuse a non-finite or out-of-range command (SetpointRejected) before anything
is sent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.attitude_loop import AttitudeLoop
from companion.controllers.base import measured_airspeed
from mavlink_bridge.core.messages import Message
from mavlink_bridge.core.vocabulary import AttitudeCommand, GuidanceCommand, VehicleState, wrap_pi
from mavlink_bridge.dialects import ardupilot
from mavlink_bridge.dialects.setpoints import (
    ATTITUDE_TARGET_ID,
    attitude_payload,
    check_guidance,
    encode_attitude,
    encode_guidance,
    encode_path,
)
from mavlink_bridge.wire.link import Target

Send = Callable[[Message], None]
SendPayload = Callable[[int, bytes], bool]
"""Link.send_payload: (message id, payload in wire order) -> sent (False: send the message)."""
Clock = Callable[[], int]
"""time_boot_ms of the companion (the link's clock)."""


class SetpointWriter:
    """Base: `hold` before control, `write` once per flown sample; both send."""

    name = ""
    needs_airspeed = False
    """Whether the writer reads the airspeed every sample (VFR_HUD at the control rate)."""

    def __init__(self, send: Send, target: Target, clock: Clock) -> None:
        self.send, self.target, self.clock = send, target, clock

    def reset(self) -> None:
        """A new flight starts."""

    def hold(self, state: VehicleState) -> None:
        self.write(state, GuidanceCommand(measured_airspeed(state), state.course_rad,
                                          state.altitude_m))

    def write(self, state: VehicleState, command: GuidanceCommand) -> None:
        raise NotImplementedError


class AttitudeWriter(SetpointWriter):
    """SET_ATTITUDE_TARGET from the attitude loop. With `send_payload` (Link.send_payload)
    each one goes out packed from its values, without a message object: the same frame;
    where that returns False (a signed link) the message is built and sent."""

    name = "attitude"
    needs_airspeed = True

    def __init__(self, send: Send, target: Target, clock: Clock,
                 loop: AttitudeLoop | None = None,
                 send_payload: SendPayload | None = None) -> None:
        super().__init__(send, target, clock)
        self.loop = loop if loop is not None else AttitudeLoop()
        self.send_payload = send_payload

    def reset(self) -> None:
        self.loop.reset()

    def hold(self, state: VehicleState) -> None:
        self._send(AttitudeCommand(state.roll_rad, state.pitch_rad, state.yaw_rad,
                                   self.loop.gains.trim_thrust))

    def write(self, state: VehicleState, command: GuidanceCommand) -> None:
        self._send(self.loop.update(state, command))

    def _send(self, command: AttitudeCommand) -> None:
        time_boot_ms = self.clock()
        if self.send_payload is not None:
            payload = attitude_payload(command, self.target, time_boot_ms=time_boot_ms)
            if payload is not None and self.send_payload(ATTITUDE_TARGET_ID, payload):
                return
        self.send(encode_attitude(command, self.target, time_boot_ms=time_boot_ms))


class PathWriter(SetpointWriter):
    name = "path"

    def write(self, state: VehicleState, command: GuidanceCommand) -> None:
        self.send(encode_path(command, state.north_m, state.east_m, self.target,
                              time_boot_ms=self.clock()))


class VelocityWriter(SetpointWriter):
    name = "velocity"

    def write(self, state: VehicleState, command: GuidanceCommand) -> None:
        self.send(encode_guidance(command, self.target, time_boot_ms=self.clock()))


@dataclass(frozen=True, slots=True)
class GuidedSettings:
    """When the guided writer sends each axis (vehicle time, SI units)."""

    course_deadband_rad: float = math.radians(0.05)
    airspeed_deadband_mps: float = 0.02
    altitude_deadband_m: float = 0.02
    refresh_s: float = 0.5
    """Every axis is sent again at least this often, changed or not."""
    bank_limit_rad: float = math.radians(30.0)
    """Sent as GUIDED_CHANGE_HEADING's lateral acceleration limit, g tan(bank)."""


class GuidedWriter(SetpointWriter):
    name = "guided"

    def __init__(self, send: Send, target: Target, clock: Clock,
                 settings: GuidedSettings = GuidedSettings()) -> None:
        super().__init__(send, target, clock)
        self.settings = settings
        self.sent = 0
        self.reset()

    def reset(self) -> None:
        inf = -math.inf
        self._last = [math.nan, math.nan, math.nan]  # course, airspeed, altitude
        self._at = [inf, inf, inf]

    def hold(self, state: VehicleState) -> None:
        """Nothing: in GUIDED, ArduPlane loiters about the point where it was taken."""

    def write(self, state: VehicleState, command: GuidanceCommand) -> None:
        check_guidance(command)
        s, t, last, at = self.settings, state.time_s, self._last, self._at
        due = t - s.refresh_s
        course = command.course_rad
        if at[0] <= due or not abs(wrap_pi(course - last[0])) <= s.course_deadband_rad:
            self._out(0, t, course,
                      ardupilot.change_course(self.target, course, s.bank_limit_rad))
        speed = command.airspeed_mps
        if at[1] <= due or not abs(speed - last[1]) <= s.airspeed_deadband_mps:
            self._out(1, t, speed, ardupilot.change_speed(self.target, speed))
        alt = command.altitude_m
        if at[2] <= due or not abs(alt - last[2]) <= s.altitude_deadband_m:
            self._out(2, t, alt, ardupilot.change_altitude(self.target, alt))

    def _out(self, axis: int, t: float, value: float, msg: Message) -> None:
        self.send(msg)
        self._last[axis], self._at[axis] = value, t
        self.sent += 1


WRITERS: dict[str, type[SetpointWriter]] = {
    w.name: w for w in (AttitudeWriter, PathWriter, VelocityWriter, GuidedWriter)}
