"""fw-identify's flight: the excitation flown by the companion's own session.

Everything that makes fw-companion safe is the companion's, used as it is
(companion/session/): the pre-engage checks and the modes it may take the vehicle from,
the takeover rule (anyone else's mode change ends the flight, nothing more is
commanded), the hand-back at the end, --dry-run and the --fence. What is fw-identify's:
the controller (a hold), the attitude loop with the excitation on top
(identify_excitation), the streams the fit needs at the control rate, and the check
that they arrive at it (`StreamRateCheck`) before the first input.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections import Counter

from companion.attitude_loop import load_attitude_gains
from companion.cli import EXIT_REFUSED, exit_status, fly_session
from companion.identify import identification_path
from companion.onboard_id import OnboardIdentity
from companion.session import CompanionSession, SessionConfig, SessionOutcome
from companion.session.rules import EngageLimits, Fence
from fwuav_tools.identify_excitation import ExcitationLoop, ExcitationPlan, HoldController
from mavlink_bridge.core import ids
from mavlink_bridge.core.errors import ConfigError, LinkError
from mavlink_bridge.wire.framing import frame_message_id
from mavlink_bridge.wire.identity import COMPANION_HEARTBEAT
from mavlink_bridge.wire.link import Link

PROG = "fw-identify"
NEEDED_STREAMS = ("ATTITUDE", "SERVO_OUTPUT_RAW")
"""Asked at the control rate beside the position and VFR_HUD the session asks for."""
TICK = "LOCAL_POSITION_NED"
MIN_RATE_SHARE = 0.8
"""Each needed stream must arrive at least this often per position sample."""
log = logging.getLogger(PROG)


class StreamRateCheck:
    """Counts the frames of the needed streams against the position's (an on_frame
    observer of the session); `why_not()` says which arrive too seldom."""

    def __init__(self, names: tuple[str, ...] = NEEDED_STREAMS) -> None:
        self._ids = {ids.message_id(n): n for n in (*names, TICK)}
        self.counts: Counter[str] = Counter()

    def observe(self, frames: list[bytes]) -> None:
        for frame in frames:
            name = self._ids.get(frame_message_id(frame))  # type: ignore[arg-type]
            if name is not None:
                self.counts[name] += 1

    def restart(self) -> None:
        self.counts.clear()

    def why_not(self) -> str:
        ticks = self.counts[TICK]
        if ticks < 50:
            return f"only {ticks} position samples before the first input"
        slow = [f"{n} {self.counts[n] / ticks:.0%}" for n in self._ids.values()
                if n != TICK and self.counts[n] < MIN_RATE_SHARE * ticks]
        return ("streams slower than the position samples: " + ", ".join(slow)) if slow else ""


def session_config(args: argparse.Namespace, plan: ExcitationPlan) -> SessionConfig:
    """The companion's session settings for the excitation flight."""
    modes = None if args.from_modes is None else tuple(
        m for m in args.from_modes.split(",") if m.strip())
    try:
        limits = EngageLimits(min_altitude_m=args.min_altitude,
                              min_airspeed_mps=args.min_airspeed, from_modes=modes)
        fence = None if args.fence is None else Fence.parse(args.fence)
    except ConfigError as exc:
        raise ConfigError(f"--fence/--min-altitude/--min-airspeed: {exc}") from None
    return SessionConfig(setpoint="attitude", autopilot=args.autopilot,
                         duration_s=plan.duration_s, diverged_m=math.inf,
                         handback_mode=args.handback_mode, limits=limits,
                         timeout_s=args.timeout, dry_run=args.dry_run, fence=fence,
                         telemetry_rate_hz=args.rate, strict_rate=True,
                         extra_streams=NEEDED_STREAMS,
                         lockstep=getattr(args, "lockstep", False))


def fly_excitation(args: argparse.Namespace, plan: ExcitationPlan) -> int:
    """Fly the plan over --connect, recording --tlog; the companion's exit status, or
    EXIT_REFUSED when the excitation did not run to its end."""
    config = session_config(args, plan)
    gains = load_attitude_gains(args.attitude_gains)
    check = StreamRateCheck()
    loop = ExcitationLoop(plan, gains, ready=check.why_not, on_reset=check.restart)
    try:
        # with no --sysid nothing is sent (no heartbeat) until the vehicle is heard
        link = Link.open(args.connect, source_system=args.sysid or 1,
                         source_component=ids.MAV_COMP_ID_ONBOARD_COMPUTER,
                         tlog_path=args.tlog,
                         heartbeat=COMPANION_HEARTBEAT if args.sysid else None)
    except (ConfigError, LinkError) as exc:
        raise type(exc)(f"--connect {args.connect!r}: {exc}") from None
    print(f"{PROG}: -- connected to {args.connect}; recording {args.tlog}", file=sys.stderr)
    print(f"{PROG}: -- excitation {plan.duration_s:.0f} s within {plan.envelope.line()}",
          file=sys.stderr)
    session = CompanionSession(link, HoldController(), identification_path(), config, loop)
    session.on_frame.append(check.observe)
    identity = OnboardIdentity(link, args.sysid)
    session.on_status.append(identity.on_status)
    try:
        outcome = fly_session(session, identity, None)
    finally:
        link.close()
    if isinstance(outcome, int):
        return outcome
    return _report(outcome, loop, plan)


def _report(outcome: SessionOutcome, loop: ExcitationLoop, plan: ExcitationPlan) -> int:
    print(f"{PROG}: -- flown: {outcome.end_reason}; " + (
        "handed back" if outcome.clean else "hand-back not confirmed"), file=sys.stderr)
    status = exit_status(outcome)
    if status:
        return status
    if loop.aborted:
        print(f"{PROG}: error: excitation stopped: {loop.aborted}", file=sys.stderr)
        return EXIT_REFUSED
    if not loop.started:
        print(f"{PROG}: error: the flight ended before the excitation", file=sys.stderr)
        return EXIT_REFUSED
    return 0
