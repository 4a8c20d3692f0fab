"""Receiving: what the link brought, into the session's state, one position sample at a
time.

The main thread wakes once per position sample (a subscription to LOCAL_POSITION_NED),
not once per message; in flight it reads the sockets itself (Link.foreground). Every
sample is flown, in order, so that the controller sees the same 10 ms sequence as
in-process; after a stall the waiting samples are flown one after the other and counted
late; those more than `max_lag_s` behind the newest are dropped and count as missed
(`samples`). The status messages of a batch (HEARTBEAT, COMMAND_ACK, STATUSTEXT) are
taken before its samples: a mode change is known as soon as it is received. A TIMESYNC
request goes out every `timesync_period_s`, also in a silence.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Iterator

from companion.session.state import SessionState
from companion.session.support import Tally
from mavlink_bridge.core import ids
from mavlink_bridge.core.logs import severity_level, severity_name
from mavlink_bridge.core.messages import Message
from mavlink_bridge.core.vocabulary import VehicleState
from mavlink_bridge.dialects.telemetry import DECODED_TYPES

TICK_MESSAGE = "LOCAL_POSITION_NED"
"""The message that makes a new VehicleState (telemetry.TelemetryDecoder) and a step."""
ORIGIN_MESSAGES = ("HOME_POSITION", "GPS_GLOBAL_ORIGIN")
READ_MESSAGES = frozenset(("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD",
                           "WIND_COV", "COMMAND_ACK", "STATUSTEXT", "TIMESYNC",
                           *ORIGIN_MESSAGES))
"""What the session reads (telemetry.TelemetryDecoder, the status, TIMESYNC, a mission's
origin): the only messages the link decodes (Link.decode_only). Every other frame is
counted and, for on_frame observers, kept raw."""
STATUS_MESSAGES = frozenset(("HEARTBEAT", "COMMAND_ACK", "STATUSTEXT"))
"""Taken before the samples of the batch they came in (the mode, who changed it, why)."""
FRAMES_KEPT = 1 << 16
"""Raw frames held for the on_frame observers between two polls: enough for the seconds
a blocking exchange takes (stream requests, the mode command) at speed-up 20."""
MODE_COMMANDS = (ids.MAV_CMD_DO_SET_MODE, ids.MAV_CMD_NAV_RETURN_TO_LAUNCH)
GUIDED_COMMANDS = (ids.MAV_CMD_GUIDED_CHANGE_SPEED, ids.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                   ids.MAV_CMD_GUIDED_CHANGE_HEADING)
POLL_S = 0.05
"""Longest wait of one poll: how often a wait looks at stop() and its deadline."""
log = logging.getLogger("fw-companion")
_MORE = re.compile(r"\(\+(\d+) more\)")


def arrival(msg: Message) -> float:
    """perf_counter when the link's I/O thread received msg (now, if it carries none)."""
    return getattr(msg, "rx_perf_s", None) or time.perf_counter()


def poll(s: SessionState, timeout_s: float) -> list[Message]:
    """What arrived, oldest first, as soon as it holds a position sample; after
    timeout_s (or stop()) whatever came, maybe nothing."""
    deadline = time.monotonic() + timeout_s
    tick, link = s.tick, s.link
    assert tick is not None
    foreground = link.in_foreground  # in flight: this thread reads the sockets itself
    msgs: list[Message] = []
    while True:
        now = time.monotonic()
        if now >= s.next_sync and not s.stop_event.is_set():  # also in a silence
            s.next_sync = now + s.config.timesync_period_s
            s.sync.request(link)
        got = link.drain()
        if s.on_frame:
            frames = link.drain_frames()
            if frames:
                for observe in s.on_frame:
                    observe(frames)
        if got:
            msgs += got
            for m in reversed(got):  # a vehicle sends its tick last: one look, mostly
                if m.get_type() == TICK_MESSAGE:
                    return msgs
        left = deadline - time.monotonic()
        if left <= 0 or s.stop_event.is_set():
            return msgs
        if foreground:
            link.pump(min(left, POLL_S))
            continue
        # sleep until the next position sample: one wake-up per tick, not per message
        if tick.get(timeout_s=min(left, POLL_S)) is not None:
            while tick.get() is not None:
                pass


def newest(s: SessionState, timeout_s: float) -> VehicleState | None:
    """The newest position sample within timeout_s (outside the flight: none is stepped).
    A batch whose ticks give no state (duplicates, reordered) waits for the next."""
    deadline = time.monotonic() + timeout_s
    s.answers.settle()
    while True:
        state_now = None
        for msg in poll(s, max(deadline - time.monotonic(), 0.0)):
            state = take(s, msg)
            if state is not None:
                state_now, s.t_rx = state, arrival(msg)
        if (state_now is not None or time.monotonic() >= deadline
                or s.stop_event.is_set()):
            if state_now is not None:
                s.answers.taken()
            return state_now


def samples(s: SessionState, first: VehicleState, tally: Tally
            ) -> Iterator[tuple[VehicleState, float]]:
    """The samples to fly, in order, each with the perf_counter of its arrival: the
    anchor, then every new one; ends at a silence of timeout_s (or stop()).

    A sample flown from a backlog (counted `late`) carries the time it waited in its
    latency; one more than max_lag_s behind the newest is dropped (counted skipped).
    """
    yield first, s.t_rx
    lag_ms = s.config.max_lag_s * 1000.0
    while True:
        msgs = poll(s, s.config.timeout_s)
        kinds = [m.get_type() for m in msgs]
        if TICK_MESSAGE not in kinds:
            return
        newest_ms = msgs[len(kinds) - 1 - kinds[::-1].index(TICK_MESSAGE)].time_boot_ms
        newest_s, oldest_s = newest_ms / 1000.0, (newest_ms - lag_ms) / 1000.0 - 1e-9
        if s.watch is not None:  # in arrival order, before the status jumps ahead
            s.watch.scan(msgs)
        batch = list(zip(msgs, kinds))
        if not STATUS_MESSAGES.isdisjoint(kinds):  # a mode change is known as soon
            for msg, kind in batch:  # as it is received: no sample of this batch is
                if kind in STATUS_MESSAGES:  # flown after it
                    take(s, msg, kind)
            batch = [(m, k) for m, k in batch if k not in STATUS_MESSAGES]
        for msg, kind in batch:
            state = take(s, msg, kind)
            if state is None:
                continue
            if state.time_s < oldest_s:
                tally.skipped += 1
                continue
            t_rx = arrival(msg)
            if too_old(s, msg, t_rx):
                s.stale_samples += 1
                continue
            tally.late += state.time_s < newest_s
            yield state, t_rx


def take(s: SessionState, msg: Message, kind: str = "") -> VehicleState | None:
    """One received message into the session's state; the new VehicleState when it
    is a position tick. `kind` is msg.get_type() when the caller has it."""
    for observe in s.on_message:
        observe(msg)
    kind = kind or msg.get_type()
    if kind in s.sync_reads:
        s.sync.on_message(msg)
    state = s.decoder.update(msg, kind) if kind in DECODED_TYPES else None
    if state is None:
        if kind == "HEARTBEAT":
            _heartbeat(s)
        elif kind == "STATUSTEXT":
            _statustext(s, msg)
        elif kind == "COMMAND_ACK":
            _ack(s, msg)
        elif kind in ORIGIN_MESSAGES and s.from_vehicle(msg) and (
                s.origin_msg is None or kind == "HOME_POSITION"):
            s.origin_msg = msg
    return state


def too_old(s: SessionState, msg: Message, t_rx: float | None = None) -> bool:
    """Older than max_sample_age_s of vehicle time by the TIMESYNC estimate (False
    until the estimate has settled); t_rx is arrival(msg) when the caller has it."""
    sync = s.sync
    if len(sync.samples) < sync.best:
        return False
    age_s = sync.age_s(msg.time_boot_ms, arrival(msg) if t_rx is None else t_rx
                       ) * sync.rate_est
    return age_s > s.config.max_sample_age_s


def _heartbeat(s: SessionState) -> None:
    status = s.decoder.status()
    if status is None:
        return
    s.status, s.status_at = status, time.monotonic()
    for observe in s.on_status:
        observe(status)


def _statustext(s: SessionState, msg: Message) -> None:
    if not s.from_vehicle(msg):
        return
    text = s.texts.add(msg)
    if text is None:
        return
    s.recent_texts.append((time.monotonic(), text))
    severity = int(getattr(msg, "severity", 4))
    log.log(severity_level(severity), "vehicle [%s]: %s", severity_name(severity), text)
    if "rejected" in text.lower():
        more = _MORE.search(text)  # a rate-limited report: "... (+N more)"
        s.rejected_vehicle += 1 + (int(more.group(1)) if more else 0)
        s.reason(text)


def _ack(s: SessionState, msg: Message) -> None:
    """Count refused GUIDED_CHANGE_*; remember a mode change ACKed to someone else."""
    if not s.from_vehicle(msg):
        return
    ours = msg.target_system in (0, s.link.source_system) and (
        msg.target_component in (0, s.link.source_component))
    command, result = int(msg.command), int(msg.result)
    if command in GUIDED_COMMANDS and ours and result != ids.MAV_RESULT_ACCEPTED:
        s.rejected_vehicle += 1
        s.reason(f"command {command} {ids.MAV_RESULT_NAMES.get(result, result)}")
    elif command in MODE_COMMANDS and not ours and result == ids.MAV_RESULT_ACCEPTED:
        s.foreign_mode_acks += 1
        s.foreign_mode_ack = (f"system {msg.target_system} component "
                              f"{msg.target_component} (mode command {command} ACKed)")
