"""The MAVLink shell around the flight loop: a vehicle known only through its messages.

    session = CompanionSession(link, controller, path, SessionConfig(...))
    outcome = session.run()            # heartbeat -> streams -> OFFBOARD -> fly -> hand back

Phases:
1. wait for the autopilot's HEARTBEAT (NoHeartbeat after `timeout_s`); the telemetry
   decoder locks onto that vehicle and setpoints are addressed to it;
2. ask for LOCAL_POSITION_NED (and VFR_HUD in attitude mode) at
   `telemetry_rate_hz` (100 Hz: the controller steps every 10 ms of vehicle time, as in
   the in-process flight);
3. stream a hold setpoint (the current course, airspeed and altitude; in attitude mode
   the current attitude at trim thrust) at HOLD_RATE_HZ of vehicle time, and after
   `offboard_stream_s` ask for OFFBOARD, again until accepted (OffboardRefused after
   `timeout_s`); the command waits for its ACK on a side thread so that the stream
   never pauses;
4. fly: the first position sample after the ACK anchors the trajectory (position,
   course, vehicle time); then every new sample goes through the one FlightLoop, and
   with `setpoint="attitude"` through the AttitudeLoop, and out as a setpoint. The
   flight ends after `duration_s` of vehicle time, on `stop()` (signals), on telemetry
   silence longer than `timeout_s`, when the vehicle leaves OFFBOARD, or on divergence;
5. hand back: ask for `handback_mode` (AUTO_LOITER) until accepted or `timeout_s`.

Every sample is flown, in order, so that the controller sees the same 10 ms sequence
as in-process; after a stall (of this machine, or of the autopilot that then sends a
burst) the waiting samples are flown one after the other and counted late; those more
than `max_lag_s` behind the newest are dropped and count as missed. The main thread
wakes once per position sample (a subscription to LOCAL_POSITION_NED), not once per
message. The hot path (one sample -> one setpoint) does no logging, sorting or
allocation beyond the command itself. Latency is measured on the wall clock from the
decode of the position sample (each is decoded when its turn comes) to the return of
link.send. Observers: callables appended to `on_message` (every received message),
`on_sample` (state, command, tracking sample, latency in us, after the setpoint left)
and `on_status` (each vehicle HEARTBEAT) - the Zenoh relay hooks in there.
"""

from __future__ import annotations

import gc
import math
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TextIO

from companion.attitude_loop import AttitudeLoop
from companion.controllers.base import Controller, measured_airspeed
from companion.flight_loop import (
    DIVERGED_M,
    FlightLoop,
    FlightResult,
    TrackingSample,
    result_of,
)
from companion.trajectories import SegmentPath
from mavlink_bridge.commands import CommandResult, set_mode
from mavlink_bridge.errors import ConfigError, FwUavError
from mavlink_bridge.link import Link, Target
from mavlink_bridge.messages import Message
from mavlink_bridge.setpoints import SetpointRejected, encode_attitude, encode_guidance
from mavlink_bridge.telemetry import TelemetryDecoder, VehicleStatus, request_streams
from mavlink_bridge.vocabulary import AttitudeCommand, Command, GuidanceCommand, VehicleState

SETPOINT_MODES = ("velocity", "attitude")
TICK_MESSAGE = "LOCAL_POSITION_NED"
"""The message that makes a new VehicleState (telemetry.TelemetryDecoder) and a step."""
STREAMED_MESSAGES = (TICK_MESSAGE,)
"""Asked for at the control rate: position ticks the loop. ATTITUDE stays at the
autopilot's rate (50 Hz): the course comes from the velocity, and the one reader of
the attitude, the MPC's disturbance estimate (heading rate), filters over seconds; every
message the companion does not need costs it ~40 us of parsing, a tenth of a sample's
budget at speed-up 20."""
AIRSPEED_STREAMS = ("VFR_HUD",)
"""Also at the control rate with --setpoint attitude, where the companion closes the
airspeed -> thrust loop itself: at the autopilot's default 10 Hz a 0.1 s-old airspeed
destabilises that loop with the tuned gains (RMSE 65 m against 0.50 m in-process); at
100 Hz they agree within 1 %. And with a controller that reads the airspeed every
sample (`Controller.reads_airspeed`: the shared limiter's lead bound, MPC, MFPC's
predictor): held at 10 Hz, MFPC-L1's crosswind RMSE was 5.04 m against 4.33 m
in-process. Otherwise (lead bound off, a law that does not read it) it stays at 10 Hz:
every received message costs the link's I/O thread tens of microseconds."""
GAP_FACTOR = 1.5
"""A sample later than this many expected periods after the previous one counts missed."""
OTHER_MODE_BEATS = 2
"""Consecutive HEARTBEATs in another mode that end the flight: one alone may be a beat
packed just before the mode changed and sent just after."""
HOLD_RATE_HZ = 20.0
"""Rate (vehicle time) of the hold setpoints before OFFBOARD; PX4 asks for >= 2 Hz."""
_POLL_S = 0.05
_MORE = re.compile(r"\(\+(\d+) more\)")
_OFFBOARD_RETRY_S = 0.25


def _arrival(msg: Message) -> float:
    """perf_counter when the link's I/O thread received msg (now, if it carries none)."""
    return getattr(msg, "rx_perf_s", None) or time.perf_counter()


class NoHeartbeat(FwUavError):  # noqa: N818 - reads as the event
    """No autopilot HEARTBEAT arrived within the timeout."""


class OffboardRefused(FwUavError):  # noqa: N818
    """The autopilot did not accept OFFBOARD (or sent no telemetry) within the timeout."""


class Interrupted(FwUavError):  # noqa: N818
    """stop() was called before control started."""


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """How the companion talks to the autopilot; times in wall seconds unless `vehicle`."""

    setpoint: str = "velocity"
    duration_s: float = 160.0
    """Flight length in vehicle time from the anchor sample."""
    timeout_s: float = 10.0
    """Wall-clock bound of each wait: heartbeat, OFFBOARD, telemetry silence, hand-back."""
    telemetry_rate_hz: float = 100.0
    offboard_stream_s: float = 1.2
    """Vehicle time of setpoint stream before asking for OFFBOARD (PX4 wants > 1 s)."""
    max_lag_s: float = 0.5
    """Waiting samples are flown in order (a burst after a stall of either machine) unless
    they are older than the newest one by more than this (vehicle s; half of PX4's
    default setpoint-loss timeout): those are dropped and count as missed."""
    handback_mode: str = "AUTO_LOITER"
    status_line: bool = False
    """Refresh a one-line status on stderr (the CLI sets it when stderr is a terminal)."""
    diverged_m: float = DIVERGED_M
    """Position error that ends the flight as diverged (inf: never, for a flight that
    does not follow its path, e.g. the step test of --identify)."""

    def __post_init__(self) -> None:
        if self.setpoint not in SETPOINT_MODES:
            raise ConfigError(f"--setpoint: {self.setpoint!r} is not one of "
                              f"{', '.join(SETPOINT_MODES)}")
        for name in ("duration_s", "timeout_s", "telemetry_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}: must be a number > 0, got {value!r}")
        if not 0.0 <= self.max_lag_s <= 10.0:
            raise ConfigError(f"max_lag_s: must be in [0, 10], got {self.max_lag_s!r}")
        if not 0.0 <= self.offboard_stream_s <= 60.0:
            raise ConfigError(f"offboard_stream_s: must be in [0, 60], got "
                              f"{self.offboard_stream_s!r}")


@dataclass(frozen=True, slots=True)
class SessionOutcome:
    """What a flight measured, beyond the flight loop's own scores."""

    result: FlightResult
    end_reason: str
    """duration | stopped | telemetry lost | left OFFBOARD (<mode>) | diverged"""
    handback: str
    """The hand-back command's result: ACCEPTED, DENIED, TIMEOUT, ..."""
    latencies_us: tuple[float, ...]
    missed_steps: int
    skipped_samples: int
    late_samples: int
    """Samples flown while a newer one was already waiting (catching up)."""
    stale_airspeed_samples: int
    """Samples whose airspeed was unknown because VFR_HUD had stopped (older than
    telemetry.AIRSPEED_MAX_AGE_S); a law that reads it fell back to the ground speed."""
    rejected_setpoints: int
    reject_reasons: tuple[str, ...]
    anchor: VehicleState
    target: Target
    streams: dict[str, str]
    """The autopilot's answer to each stream-rate request (ACCEPTED, TIMEOUT, ...)."""

    @property
    def clean(self) -> bool:
        """Flown to the end (or stopped on request) and handed back."""
        return self.end_reason in ("duration", "stopped") and self.handback == "ACCEPTED"


SampleObserver = Callable[[VehicleState, Command, TrackingSample, float], None]


class CompanionSession:
    """One flight of `controller` along `path` over `link` (see the module docstring)."""

    def __init__(self, link: Link, controller: Controller, path: SegmentPath,
                 config: SessionConfig, attitude_loop: AttitudeLoop | None = None) -> None:
        self.link, self.controller, self.path, self.config = link, controller, path, config
        if config.setpoint == "attitude" and attitude_loop is None:
            attitude_loop = AttitudeLoop()
        self.attitude_loop = attitude_loop if config.setpoint == "attitude" else None
        self.decoder = TelemetryDecoder()
        self.target = Target()
        self.loop: FlightLoop | None = None
        self.status: VehicleStatus | None = None
        self.on_message: list[Callable[[Message], None]] = []
        self.on_sample: list[SampleObserver] = []
        self.on_status: list[Callable[[VehicleStatus], None]] = []
        self._stop = threading.Event()
        self._t_rx = 0.0
        self._other_mode_beats = 0
        self._rejected_vehicle = 0
        self._rejected_local = 0
        self._reasons: list[str] = []
        self._texts = _StatusTexts()
        self._offboard_seen = False
        self._period_s = 1.0 / config.telemetry_rate_hz
        self.stream_results: dict[str, CommandResult] = {}

    def stop(self) -> None:
        """End the flight at the next sample (safe from a signal handler or a thread)."""
        self._stop.set()

    # -- receiving -------------------------------------------------------------------
    def _poll(self, timeout_s: float) -> list[Message]:
        """What arrived, oldest first, as soon as it holds a position sample; after
        timeout_s (or stop()) whatever came, maybe nothing."""
        deadline = time.monotonic() + timeout_s
        tick = self._tick
        msgs: list[Message] = []
        while True:
            got = self.link.drain()
            if got:
                msgs += got
                if any(m.get_type() == TICK_MESSAGE for m in got):
                    return msgs
            left = deadline - time.monotonic()
            if left <= 0 or self._stop.is_set():
                return msgs
            if self.link.in_foreground:  # in flight: this thread reads the sockets itself
                self.link.pump(min(left, _POLL_S))
                continue
            # sleep until the next position sample: one wake-up per tick, not per message;
            # its copy in the main queue is already there when this returns
            if tick.get(timeout_s=min(left, _POLL_S)) is not None:
                while tick.get() is not None:
                    pass

    def _newest(self, timeout_s: float) -> VehicleState | None:
        """The newest position sample within timeout_s (outside the flight: none is stepped)."""
        newest = None
        for msg in self._poll(timeout_s):
            state = self._take(msg)
            if state is not None:
                newest, self._t_rx = state, _arrival(msg)
        return newest

    def _samples(self, first: VehicleState, tally: _Tally) -> Iterator[tuple[VehicleState,
                                                                           float]]:
        """The samples to fly, in order, each with the perf_counter of its arrival on the
        link: the anchor, then every new one; ends at a silence of timeout_s (or stop()).

        A sample flown from a backlog (counted `late`) carries the time it waited in its
        latency; one more than max_lag_s behind the newest that arrived is dropped
        (counted skipped).
        """
        yield first, self._t_rx
        lag_ms = self.config.max_lag_s * 1000.0
        while True:
            msgs = self._poll(self.config.timeout_s)
            stamps = [m.time_boot_ms for m in msgs if m.get_type() == TICK_MESSAGE]
            if not stamps:
                return
            newest_s, oldest_s = stamps[-1] / 1000.0, (stamps[-1] - lag_ms) / 1000.0 - 1e-9
            for msg in msgs:
                state = self._take(msg)
                if state is None:
                    continue
                if state.time_s < oldest_s:
                    tally.skipped += 1
                    continue
                tally.late += state.time_s < newest_s
                yield state, _arrival(msg)

    def _take(self, msg: Message) -> VehicleState | None:
        for observe in self.on_message:
            observe(msg)
        state = self.decoder.update(msg)
        if state is None:
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self._heartbeat()
            elif kind == "STATUSTEXT":
                self._statustext(msg)
        return state

    def _heartbeat(self) -> None:
        status = self.decoder.status()
        if status is None:
            return
        self.status = status
        self._other_mode_beats = 0 if status.mode == "OFFBOARD" else self._other_mode_beats + 1
        for observe in self.on_status:
            observe(status)

    def _statustext(self, msg: Message) -> None:
        if self.decoder.system_id is not None and msg.get_srcSystem() != self.decoder.system_id:
            return
        text = self._texts.add(msg)
        if text is not None and "rejected" in text.lower():
            more = _MORE.search(text)  # a rate-limited report: "... (+N more)"
            self._rejected_vehicle += 1 + (int(more.group(1)) if more else 0)
            if len(self._reasons) < 10:
                self._reasons.append(text)

    # -- phases ----------------------------------------------------------------------
    def run(self) -> SessionOutcome:
        """Fly the whole session; raises NoHeartbeat, OffboardRefused or Interrupted."""
        with self.link.subscribe(TICK_MESSAGE, maxlen=256) as self._tick:
            self._wait_heartbeat()
            self._request_streams()
            # a full collection now, not in flight (~10 ms); what exists now is never
            # scanned again, so the collections in flight stay short
            gc.collect()
            gc.freeze()
            try:
                state = self._engage_offboard()
                return self._fly(state)
            finally:
                gc.unfreeze()

    def _wait_heartbeat(self) -> None:
        deadline = time.monotonic() + self.config.timeout_s
        while self.status is None:
            if self._stop.is_set():
                raise Interrupted("stopped while waiting for the autopilot's heartbeat")
            left = deadline - time.monotonic()
            if left <= 0:
                raise NoHeartbeat(f"no autopilot heartbeat on {', '.join(self.link.urls)} "
                                  f"within {self.config.timeout_s:g} s")
            self._newest(min(left, _POLL_S))
        self.target = Target(self.status.system_id, self.status.component_id)

    def _request_streams(self) -> None:
        fast_airspeed = self.attitude_loop is not None or self.controller.reads_airspeed
        names = STREAMED_MESSAGES + (AIRSPEED_STREAMS if fast_airspeed else ())
        rates = dict.fromkeys(names, self.config.telemetry_rate_hz)
        self.stream_results = request_streams(self.link, rates, target=self.target)

    def _engage_offboard(self) -> VehicleState:
        """Stream hold setpoints and ask for OFFBOARD until accepted; the anchor sample."""
        cfg = self.config
        deadline = time.monotonic() + cfg.timeout_s
        first_s: float | None = None
        request: _Background | None = None
        last = "no telemetry"
        next_try = next_hold_s = 0.0
        while True:
            if self._stop.is_set():
                raise Interrupted("stopped before OFFBOARD was accepted")
            state = self._newest(max(deadline - time.monotonic(), 0.0))
            if state is None:
                raise OffboardRefused(f"OFFBOARD not accepted within {cfg.timeout_s:g} s "
                                      f"({last})")
            if request is not None and request.done:
                if request.result.accepted:
                    return self._newest(cfg.timeout_s) or state
                last, request = f"last answer {request.result.name}", None
                next_try = time.monotonic() + _OFFBOARD_RETRY_S
            if state.time_s >= next_hold_s:  # a hold stream at HOLD_RATE_HZ suffices
                self._send(self._hold(state))
                next_hold_s = state.time_s + 1.0 / HOLD_RATE_HZ - 1e-6
            first_s = state.time_s if first_s is None else first_s
            streamed = state.time_s - first_s >= cfg.offboard_stream_s
            if request is None and streamed and time.monotonic() >= next_try:
                armed = self.status.armed if self.status is not None else True
                request = _Background(lambda a=armed: set_mode(
                    self.link, self.target, "OFFBOARD", armed=a))

    def _hold(self, state: VehicleState) -> Command:
        """Keep doing what the vehicle does: its course, airspeed, altitude (or attitude)."""
        if self.attitude_loop is not None:
            return AttitudeCommand(state.roll_rad, state.pitch_rad, state.yaw_rad,
                                   self.attitude_loop.gains.trim_thrust)
        return GuidanceCommand(measured_airspeed(state), state.course_rad, state.altitude_m)

    def _send(self, command: Command) -> bool:
        """Encode and send; a command the encoder refuses is counted, never sent."""
        try:
            if type(command) is GuidanceCommand:
                msg = encode_guidance(command, self.target, time_boot_ms=self.link.time_boot_ms())
            else:
                msg = encode_attitude(command, self.target,  # type: ignore[arg-type]
                                      time_boot_ms=self.link.time_boot_ms())
        except SetpointRejected as exc:
            self._rejected_local += 1
            if len(self._reasons) < 10:
                self._reasons.append(f"not sent: {exc.reason}")
            return False
        self.link.send(msg)
        return True

    def _fly(self, anchor: VehicleState) -> SessionOutcome:
        cfg = self.config
        path = self.path.anchored(anchor.north_m, anchor.east_m, anchor.course_rad,
                                  anchor.time_s)
        loop = self.loop = FlightLoop(self.controller, path, diverged_m=cfg.diverged_m)
        if self.attitude_loop is not None:
            self.attitude_loop.reset()
        self._offboard_seen = False
        tally = _Tally(anchor.time_s, self._period_s)
        status = _StatusLine(cfg.status_line)
        end_s = anchor.time_s + cfg.duration_s - 0.5 * self._period_s
        reason = ""
        t_wall0 = time.perf_counter()
        with self.link.foreground():
            reason = self._fly_samples(loop, anchor, tally, status, end_s)
        wall_s = time.perf_counter() - t_wall0
        status.close()
        if reason == "duration":
            tally.end(anchor.time_s + cfg.duration_s)
        sim_s = tally.last_s + self._period_s - anchor.time_s  # the time the steps flew
        handback = self._hand_back()
        return SessionOutcome(
            result_of(loop, wall_s, sim_s), reason, handback, tuple(tally.latencies_us),
            tally.missed, tally.skipped, tally.late, self.decoder.stale_airspeed,
            self._rejected_vehicle + self._rejected_local,
            tuple(self._reasons), anchor, self.target,
            {n: r.name for n, r in self.stream_results.items()})

    def _fly_samples(self, loop: FlightLoop, anchor: VehicleState, tally: _Tally,
                     status: _StatusLine, end_s: float) -> str:
        """Step on every sample until the end; why it ended."""
        for state, t_rx in self._samples(anchor, tally):
            if state.time_s >= end_s:
                return "duration"
            self._step(loop, state, t_rx, tally)
            status.show(state.time_s - anchor.time_s, loop.last, tally)
            reason = self._why_stop(loop)
            if reason:
                return reason
        return "stopped" if self._stop.is_set() else "telemetry lost"

    def _step(self, loop: FlightLoop, state: VehicleState, t_rx: float,
              tally: _Tally) -> None:
        """The hot path: sample -> controller (-> attitude loop) -> setpoint out."""
        command = loop.command_for(state)
        attitude = self.attitude_loop
        out = attitude.update(state, command) if attitude is not None else command
        self._send(out)
        latency_us = (time.perf_counter() - t_rx) * 1e6
        loop.score_pending()
        tally.add(state.time_s, latency_us)
        for observe in self.on_sample:
            observe(state, out, loop.last, latency_us)  # type: ignore[arg-type]

    def _why_stop(self, loop: FlightLoop) -> str:
        """Why the flight must end after this sample ('' to go on)."""
        if self._stop.is_set():
            return "stopped"
        if loop.diverged:
            return "diverged"
        status = self.status
        if status is not None:
            if status.mode == "OFFBOARD":
                self._offboard_seen = True
            elif self._offboard_seen and self._other_mode_beats >= OTHER_MODE_BEATS:
                return f"left OFFBOARD ({status.mode})"
        return ""

    def _hand_back(self) -> str:
        """Ask for the hand-back mode until accepted or the timeout; the last answer."""
        deadline = time.monotonic() + self.config.timeout_s
        result = "TIMEOUT"
        while time.monotonic() < deadline:
            armed = self.status.armed if self.status is not None else True
            answer = set_mode(self.link, self.target, self.config.handback_mode, armed=armed,
                              attempts=3, ack_timeout_s=0.3)
            result = answer.name
            if answer.accepted:
                break
            time.sleep(0.1)
        return result


class _Tally:
    """Latencies and missed sample periods of one flight: appends and adds, no more."""

    def __init__(self, anchor_s: float, period_s: float) -> None:
        self.period_s = period_s
        self.last_s = anchor_s - period_s
        self.latencies_us: list[float] = []
        self.last_latency_us = 0.0
        self.missed = self.skipped = self.late = 0

    def add(self, time_s: float, latency_us: float) -> None:
        """One stepped sample."""
        self.latencies_us.append(latency_us)
        self.last_latency_us = latency_us
        gap = time_s - self.last_s
        if gap > GAP_FACTOR * self.period_s:
            self.missed += max(1, round(gap / self.period_s) - 1)
        self.last_s = time_s

    def end(self, end_s: float) -> None:
        """Periods between the last stepped sample and the end of the flight were missed."""
        self.missed += max(0, round((end_s - self.last_s) / self.period_s) - 1)


class _Background:
    """A blocking call on a daemon thread; `done` and `result` when it returns."""

    def __init__(self, call: Callable[[], CommandResult]) -> None:
        self.result = CommandResult(0, None, 0, 0.0)
        self._call = call
        self._thread = threading.Thread(target=self._run, name="companion-command", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self.result = self._call()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()


class _StatusTexts:
    """Reassembles STATUSTEXT chunks (MAVLink 2: same `id`, 50 characters each)."""

    CHUNK = 50

    def __init__(self) -> None:
        self._parts: dict[int, list[str]] = {}

    def add(self, msg: Message) -> str | None:
        """The whole text once its last chunk is in (at once for an unchunked one)."""
        text = str(msg.text).split("\x00", 1)[0]
        chunk_id = int(getattr(msg, "id", 0) or 0)
        if chunk_id == 0:
            return text
        if len(self._parts) > 16 and chunk_id not in self._parts:
            self._parts.pop(next(iter(self._parts)))
        parts = self._parts.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) < self.CHUNK:
            return "".join(self._parts.pop(chunk_id))
        return None


class _StatusLine:
    """A '\\r'-refreshed line on stderr at most 4 times a second (if enabled)."""

    def __init__(self, enabled: bool, stream: TextIO | None = None) -> None:
        self.enabled, self._err = enabled, stream if stream is not None else sys.stderr
        self._next = 0.0
        self._shown = False

    def show(self, t_s: float, sample: TrackingSample | None, tally: _Tally) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next or sample is None:
            return
        self._next = now + 0.25
        self._shown = True
        self._err.write(f"\r t {t_s:7.1f} s  error {sample.error_m:7.2f} m  cross-track "
                        f"{sample.xtrack_m:6.2f} m  latency {tally.last_latency_us:6.0f} us  "
                        f"missed {tally.missed}  ")
        self._err.flush()

    def close(self) -> None:
        if self._shown:
            self._err.write("\n")
            self._err.flush()
