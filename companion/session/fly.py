"""Phase 7, the flight: every new sample through the one FlightLoop and out through the
dialect's setpoint writer (companion.setpoint_writers).

The anchor sample starts the trajectory. The flight ends after `duration_s` of vehicle
time, on `stop()` (signals), on telemetry silence longer than `timeout_s`, on
divergence, on leaving the `fence`, or when the vehicle leaves the control mode by
anyone else's action (pilot, ground station, failsafe): control taken away. With
`retake` N, a change that was the autopilot's own failsafe after a link loss is undone
up to N times (companion.session.retake), the flight's end unchanged.

Latency is measured on the wall clock from the decode of the position sample to the
return of the setpoint's send. Over a slow link, with `predict`, the controller acts on
the state predicted for when the setpoint lands (companion.prediction); the sample
itself is what is scored. After a silence, the samples flown before a heartbeat says
whose the mode is are held unscored (companion.session.linkloss).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from companion.flight_loop import FlightLoop
from companion.mission_download import path_end_s
from companion.prediction import lead_s, predict
from companion.session.engage import anchored
from companion.session.linkloss import LinkLossWatch
from companion.session.receive import samples
from companion.session.retake import retake
from companion.session.state import SessionState
from companion.session.support import StatusLine, Tally
from mavlink_bridge.core.logs import LIBRARY, off_the_loop
from mavlink_bridge.core.vocabulary import GuidanceCommand, VehicleState
from mavlink_bridge.dialects.setpoints import SetpointRejected
from mavlink_bridge.wire.link import LinkCounters

TAKEOVER_GRACE_S = 0.5
"""Wall seconds after the mode ACK within which a heartbeat in the old mode may still be
one packed before the change."""
LEAD_FILTER = 0.01
"""Weight of each sample's lead in the filtered one (a time constant of ~100 samples)."""
PROGRESS_EVERY_S = 10.0
"""Vehicle seconds between two progress lines in the log."""
LINK_PROBLEMS = ("bad_crc", "bad_signature", "bad_data", "lost", "dropped", "send_failures",
                 "io_errors", "spoofed", "tcp_dropped")
"""Link counters that are logged (once each, then counted) as soon as they move."""
log = logging.getLogger("fw-companion")


@dataclass(frozen=True, slots=True)
class Flight:
    """What the flight phase hands to the end (companion.session.handback)."""

    loop: FlightLoop
    tally: Tally
    anchor: VehicleState
    reason: str
    """duration | stopped | telemetry lost | diverged | fence | control taken away."""
    wall_s: float
    sim_s: float
    """Vehicle time the steps flew: from the anchor to one period after the last."""
    stale_airspeed: int
    reordered: int


def fly(s: SessionState, anchor: VehicleState) -> Flight:
    """Fly from the anchor sample to the end (see the module docstring)."""
    cfg = s.config
    assert s.writer is not None and s.profile is not None and s.tick is not None
    if cfg.retake and not cfg.dry_run:
        s.watch = LinkLossWatch(s.target.system_id, s.target.component_id,
                                s.profile.control_mode, anchor.time_s)
    path = anchored(s, anchor, f"flying {s.controller.name} for {cfg.duration_s:g} s")
    s.anchor_ne = (anchor.north_m, anchor.east_m)
    # a dry run's vehicle does not follow: its error grows without bound
    diverged_m = math.inf if cfg.dry_run else cfg.diverged_m
    loop = s.loop = FlightLoop(s.controller, path, diverged_m=diverged_m)
    log_link_problems(s)  # the counters at the start of the flight
    tally = Tally(anchor.time_s, s.period_s)
    decoder = s.decoder
    before = (decoder.stale_airspeed, decoder.reordered)
    ts = s.sync.summary()
    log.info("timesync: offset %.6f s, round trip %.2f ms, clock rate %.4f (%d exchanges)",
             ts["offset_s"], ts["rtt_min_s"] * 1e3, ts["rate"], ts["exchanges"])
    status = StatusLine(cfg.status_line)
    stop_s = min(anchor.time_s + cfg.duration_s, path_end_s(path))  # a landing ends it
    end_s = stop_s - 0.5 * s.period_s
    t_wall0 = time.perf_counter()
    s.tick.paused = True  # in flight receive.poll reads the sockets itself
    try:
        with s.link.foreground(), off_the_loop(log.name, LIBRARY):
            reason = fly_samples(s, loop, anchor, tally, status, end_s)
    finally:
        s.tick.paused = False
    wall_s = time.perf_counter() - t_wall0
    # the samples of the flight itself (the hand-back reads telemetry too)
    stale_airspeed = decoder.stale_airspeed - before[0]
    reordered = decoder.reordered - before[1]
    status.close()
    if reason == "duration":
        tally.end(stop_s)
    sim_s = tally.last_s + s.period_s - anchor.time_s  # the time the steps flew
    return Flight(loop, tally, anchor, reason, wall_s, sim_s, stale_airspeed, reordered)


def fly_samples(s: SessionState, loop: FlightLoop, anchor: VehicleState, tally: Tally,
                status: StatusLine, end_s: float) -> str:
    """Step on every sample until the end; why it ended."""
    next_progress_s = anchor.time_s + PROGRESS_EVERY_S
    for state, t_rx in samples(s, anchor, tally):
        if state.time_s >= end_s:
            return "duration"
        if state.time_s >= next_progress_s:
            next_progress_s += PROGRESS_EVERY_S
            progress(s, state.time_s - anchor.time_s, loop, tally)
        if s.held:
            score_held(s, loop)
        reason = why_stop(s, loop, state)
        if reason == "control taken away" and s.config.retake:
            retaken = retake(s, loop, tally, state)
            if retaken is None:
                return reason
            state, t_rx = retaken, s.t_rx
            if state.time_s >= end_s:
                return "duration"
        elif reason:
            return reason
        step(s, loop, state, t_rx, tally)
        if status.enabled:
            status.show(state.time_s - anchor.time_s, loop.last, tally)
        if loop.diverged:
            return "diverged"
    return "stopped" if s.stop_event.is_set() else "telemetry lost"


def step(s: SessionState, loop: FlightLoop, state: VehicleState, t_rx: float,
         tally: Tally) -> None:
    """The hot path: sample -> controller -> the dialect's setpoint out. Over a slow
    link the controller acts on the state predicted for when the setpoint lands
    (companion.prediction); the sample itself is what is scored."""
    lead = _lead(s, state, t_rx) if s.config.predict else 0.0
    flown = predict(state, lead) if lead else state
    command: GuidanceCommand = loop.command_for(  # type: ignore[assignment]
        flown, state if lead else None)
    s.dry_time_s = state.time_s
    if lead:
        s.predicted_samples += 1
    try:
        if s.answers.enabled:  # its messages and the answer in one datagram
            with s.answers.sample():
                s.writer.write(flown, command)  # type: ignore[union-attr]
        else:
            s.writer.write(flown, command)  # type: ignore[union-attr]
    except SetpointRejected as exc:
        s.rejected_local += 1
        s.reason(f"not sent: {exc.reason}")
    latency_us = (time.perf_counter() - t_rx) * 1e6
    loop.controller.catch_up()  # the law's deferred work, after the setpoint left
    if s.watch is not None and s.watch.unconfirmed:
        pending = loop.take_pending()  # scored once a heartbeat says the mode is ours
        if pending is not None:
            s.held.append(pending)
    else:
        loop.score_pending()
    tally.add(state.time_s, latency_us)
    for observe in s.on_sample:
        observe(state, command, loop.last, latency_us)  # type: ignore[arg-type]


def _lead(s: SessionState, state: VehicleState, t_rx: float) -> float:
    """Vehicle seconds from this sample to its setpoint landing, by TIMESYNC (0 until
    the estimate has settled, and for a lead too short to predict)."""
    sync = s.sync
    if len(sync.samples) < sync.best:
        return 0.0
    age = sync.age_s(round(state.time_s * 1000.0), t_rx)
    raw = lead_s(age, sync.rtt_s, sync.rate_est, min_lead_s=0.0)
    # filtered over ~1 s of samples: a jittering lead would make the predicted
    # samples jump (and their times run backwards) from one step to the next
    s.lead_s += LEAD_FILTER * (raw - s.lead_s)
    return s.lead_s if s.lead_s >= s.config.min_predict_lead_s else 0.0


def why_stop(s: SessionState, loop: FlightLoop, state: VehicleState) -> str:
    """Why the flight must end before this sample is flown ('' to go on)."""
    if s.stop_event.is_set():
        return "stopped"
    fence = s.config.fence
    if fence is not None and not s.config.dry_run:
        breach = fence.breach(state, s.anchor_ne)
        if breach:
            s.fence_breach = f"{breach} at {state.time_s:.2f} s"
            log.warning("fence: %s; ending the flight", s.fence_breach)
            return "fence"
    if loop.diverged:
        return "diverged"
    status, control = s.status, s.profile.control_mode  # type: ignore[union-attr]
    if status is None or s.config.dry_run:
        return ""
    if status.mode == control:
        s.control_seen = True
        return ""
    if s.control_seen or s.status_at > s.mode_acked_at + TAKEOVER_GRACE_S:
        s.takeover = s.takeover_seen(state.time_s)
        return "control taken away"
    return ""


def score_held(s: SessionState, loop: FlightLoop) -> None:
    """Once a heartbeat after a silence says the mode is still ours, score the
    samples flown meanwhile (another mode: retake drops them)."""
    watch = s.watch
    assert watch is not None and s.profile is not None
    if not watch.unconfirmed and watch.mode == s.profile.control_mode:
        for pending in s.held:
            loop.score(pending)
        s.held.clear()


def progress(s: SessionState, t_s: float, loop: FlightLoop, tally: Tally) -> None:
    """One progress line (every PROGRESS_EVERY_S of vehicle time, off the hot path's
    per-sample work)."""
    sample = loop.last
    if sample is not None:
        log.info("t %.0f s: error %.3f m, cross-track %.3f m, latency %.0f us, "
                 "missed %d, rejected %d", t_s, sample.error_m, sample.xtrack_m,
                 tally.last_latency_us, tally.missed, s.rejected)
    log_link_problems(s)


def log_link_problems(s: SessionState) -> None:
    """A warning the first time each link problem counter moves in flight (before it,
    a udpin link has no peer to send to yet); the totals when the flight ends."""
    counters: LinkCounters = s.link.counters()
    if s.link_base is None:
        s.link_base = counters
        return
    for name in LINK_PROBLEMS:
        value = getattr(counters, name) - getattr(s.link_base, name)
        if value > 0 and name not in s.link_logged:
            s.link_logged.add(name)
            detail = (f" (last: {s.link.last_io_error})"
                      if name == "io_errors" and getattr(s.link, "last_io_error", None)
                      else "")
            log.warning("link: %s %d%s; counted from now on, totals when the flight ends",
                        name.replace("_", " "), value, detail)
