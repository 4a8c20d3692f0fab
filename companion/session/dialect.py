"""Phase 2, the dialect: the firmware's profile and the setpoint writer that speaks it.

`autopilot` auto takes the firmware from the heartbeat's autopilot field (PX4 or
ArduPilot, anything else refused: EngageRefused); the setpoint mode defaults to the
firmware's (mavlink_bridge.dialects.autopilots) and must be one it flies. A dry run's writer
prints each setpoint as one JSON line on stdout instead of sending it.
"""

from __future__ import annotations

import json
import logging

from companion.session.rules import EngageRefused
from companion.session.state import SessionState
from companion.setpoint_writers import WRITERS, AttitudeWriter, GuidedWriter, SetpointWriter
from mavlink_bridge.core.errors import ConfigError
from mavlink_bridge.core.messages import Message, message_to_dict
from mavlink_bridge.dialects.autopilots import autopilot_label, profile_for

log = logging.getLogger("fw-companion")


def choose_dialect(s: SessionState) -> None:
    """The firmware's profile and setpoint writer (EngageRefused if not ours)."""
    assert s.status is not None
    seen = profile_for(s.status.autopilot)
    wanted = s.config.autopilot
    if seen is None or wanted not in ("auto", seen.name):
        says = autopilot_label(s.status.autopilot)
        if seen is None:
            raise EngageRefused(f"the vehicle's heartbeat says {says}: fw-companion "
                                "speaks PX4 and ArduPilot only")
        raise EngageRefused(f"--autopilot {wanted}, but the vehicle's heartbeat says {says}")
    try:
        setpoint = s.config.check_dialect(seen)
    except ConfigError as exc:
        raise EngageRefused(str(exc)) from None
    s.profile = seen
    s.writer = make_writer(s, setpoint)
    log.info("dialect: %s, %s setpoints, control mode %s", seen.label, setpoint,
             seen.control_mode)


def make_writer(s: SessionState, setpoint: str) -> SetpointWriter:
    """The writer of this setpoint mode, sending on the link (printing in a dry run)."""
    send = (lambda msg: print_setpoint(s, msg)) if s.config.dry_run else s.link.send
    clock = s.link.time_boot_ms
    if setpoint == "attitude":  # packed from values where the link can (send_payload)
        fast = None if s.config.dry_run else getattr(s.link, "send_payload", None)
        return AttitudeWriter(send, s.target, clock, s.attitude_loop, fast)
    if setpoint == "guided":
        return GuidedWriter(send, s.target, clock, s.guided)
    return WRITERS[setpoint](send, s.target, clock)


def print_setpoint(s: SessionState, msg: Message) -> None:
    """A dry run's 'send': the message as one JSON line on stdout, with the vehicle
    time of the sample it answers."""
    s.dry_run_sent += 1
    line = {"time_s": s.dry_time_s, "message": message_to_dict(msg)["message"]}
    s.out.write(json.dumps(line) + "\n")
