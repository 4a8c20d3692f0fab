"""A MAVLink 2 link over one or several connection strings, with heartbeat and counters.

    link = Link.open("udpin:0.0.0.0:14540", source_system=1, source_component=191)
    msg = link.recv(timeout_s=0.1)          # decoded pymavlink message or None
    link.send(setpoints.encode_guidance(cmd, target))

Threading: each Link runs one I/O thread (daemon) that reads every socket, parses
frames with pymavlink, keeps the counters and the peer table, writes the .tlog, and
sends our HEARTBEAT every `HeartbeatSpec.period_s` (1 s) - the caller pumps nothing.
Received messages wait in a bounded queue for `recv()`/`drain()` (when it is full the
oldest is dropped and counted); `subscribe()` gives extra queues that see the same
messages, so a command waiting for its COMMAND_ACK never steals telemetry from the
main consumer. `send()` may be called from any thread: one lock orders packing
(sequence numbers, signing) and writing.

A control loop that waits for each sample can receive in its own thread instead:
inside `with link.foreground():` the I/O thread stops reading (it keeps the heartbeat)
and `pump(timeout_s)` selects, reads and parses in the caller, queueing as the I/O
thread would. That saves the two thread hand-offs per sample (the I/O thread's wake-up,
then the GIL passing back to the waiting consumer), the larger part of the cost of a
small message in CPython. A sender packs a loop iteration's messages into one datagram
with `with link.batch():`, as PX4 does, so its receiver wakes once per iteration.

A consumer that reads a few message types says so with `decode_only(names)`: the other
frames are cut, checksummed, counted and logged but never decoded (mavlink_bridge.wire.framing),
and `keep_frames()` hands the raw bytes of every frame to one that republishes them.

Peers are tracked per (system id, component id) (mavlink_bridge.wire.peers); one is alive
while its last HEARTBEAT is younger than `heartbeat_timeout_s` (3 s). The .tlog holds
both directions (mavlink_bridge.wire.tlog), readable by pymavlink's mavlogdump.py.
The plain-dict form of a message for Zenoh is `message_to_dict` (mavlink_bridge.core.messages).
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import select
import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from mavlink_bridge.core import ids
from mavlink_bridge.core.errors import ConfigError, LinkError
from mavlink_bridge.core.messages import Message, message_source, message_to_dict
from mavlink_bridge.wire.connections import open_transport
from mavlink_bridge.wire.delay import MAX_DELAY_S, DelayLine
from mavlink_bridge.wire.framing import Framer, encode_v2, frame_v2
from mavlink_bridge.wire.identity import (
    COMPANION_HEARTBEAT,
    DEFAULT_TARGET,
    HeartbeatSpec,
    SigningSpec,
    Target,
    apply_signing,
    server_urls,
)
from mavlink_bridge.wire.peers import PeerInfo, PeerTable
from mavlink_bridge.wire.tlog import SENT_CHANNEL, TlogWriter
from mavlink_bridge.wire.transport import (
    SERIAL_TX_BUFFER_BYTES,
    Transport,
    parse_url,
)

__all__ = [
    "COMPANION_HEARTBEAT",
    "DEFAULT_TARGET",
    "HeartbeatSpec",
    "Link",
    "LinkCounters",
    "PeerInfo",
    "SigningSpec",
    "Subscription",
    "Target",
    "message_to_dict",
    "server_urls",
]

BATCH_BYTES = 1400
"""Largest write of a batch(): one UDP datagram within a 1500-byte Ethernet MTU with
room for IP/UDP headers and tunnels (a MAVLink 2 frame is at most 280 bytes)."""
_MAX_PARSERS = 256
PIN_EXPIRY_S = 3.0
"""A pinned system's address is forgotten after this long without a frame from it."""
_MAINTAIN_S = 0.1
_MAX_WAIT_S = 0.2


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """Totals since open; `lost` and `gaps` are summed over peers (see Link.peers())."""

    received: int
    sent: int
    bad_crc: int
    bad_signature: int
    bad_data: int
    """Other unparseable bytes (noise between frames, impossible lengths)."""
    lost: int
    gaps: int
    dropped: int
    """Messages dropped because recv() was not called often enough."""
    send_failures: int
    """Frames that reached no peer on any endpoint (none connected yet, or an error)."""
    io_errors: int
    """Unexpected errors of the I/O thread (the last one is in Link.last_io_error)."""
    tx_dropped: int = 0
    """Frames a serial endpoint dropped because its transmit buffer was full: more was
    sent than baud / 10 bytes/s carries (mavlink_bridge.wire.uart)."""
    undecoded: int = 0
    """Good frames received (and counted in `received`) but not decoded: their type is
    outside Link.decode_only()."""
    spoofed: int = 0
    """Frames claiming a pinned system from another address (pin_sources())."""
    tcp_dropped: int = 0
    """Frames not sent to a TCP peer whose socket could take no more (it stopped reading,
    or reads slower than we send); the other peers got them (mavlink_bridge.wire.transport)."""
    tcp_closed: int = 0
    """TCP peers closed after taking nothing for transport.STALL_CLOSE_S."""


class Subscription:
    """A private queue of received messages of some types (all types if none given)."""

    def __init__(self, link: Link, types: frozenset[str], maxlen: int) -> None:
        self._link, self.types = link, types
        self._queue: collections.deque[Message] = collections.deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.paused = False
        """While True nothing is queued (its types are still decoded): for a consumer
        that reads another way for a while (the companion's flight, in foreground())."""

    def _offer_many(self, msgs: list[Message]) -> None:
        """Queue those of one read that are of our types (one lock for all of them)."""
        if self.paused:
            return
        types = self.types
        mine = [m for m in msgs if m.get_type() in types] if types else msgs
        if mine:
            with self._cond:
                self._queue.extend(mine)
                self._cond.notify()

    def get(self, timeout_s: float = 0.0) -> Message | None:
        """The next message, waiting up to timeout_s; None if none came."""
        with self._cond:
            if not self._queue and timeout_s > 0:
                self._cond.wait_for(lambda: bool(self._queue), timeout_s)
            return self._queue.popleft() if self._queue else None

    def close(self) -> None:
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_ids(source_system: int, source_component: int) -> None:
    for name, value in (("source_system", source_system), ("source_component", source_component)):
        if not isinstance(value, int) or not 1 <= value <= 255:
            raise ConfigError(f"{name} {value!r} outside 1..255")


class Link:
    """One MAVLink identity (our system/component id) on one or more endpoints.

    Every frame we send goes to every endpoint; messages from all endpoints arrive in
    one queue. Use Link.open / Link.open_server, and close() (or `with`) when done.
    """

    def __init__(
        self,
        transports: list[Transport],
        ident: tuple[int, int],
        tlog: TlogWriter | None,
        heartbeat: HeartbeatSpec | None,
        signing: SigningSpec | None,
        peers: PeerTable,
        queue_size: int,
        send_delay_s: float = 0.0,
    ) -> None:
        self._transports = transports
        self._endpoint_urls = [t.endpoint.url for t in transports]  # a property: built per call
        self._delay = (DelayLine(send_delay_s, self._write_now, "mavlink-delay")
                       if send_delay_s > 0 else None)
        self.source_system, self.source_component = ident
        self._tlog, self._heartbeat, self._signing = tlog, heartbeat, signing
        self._peers = peers
        self._mav = ids.dialect.MAVLink(None, srcSystem=ident[0], srcComponent=ident[1])
        if signing is not None:
            apply_signing(signing, self._mav, outgoing=True)
        self._send_lock = threading.Lock()
        self._batch: list[bytes] | None = None  # frames held by batch(), under _send_lock
        self._batch_depth = 0
        self._count_lock = threading.Lock()
        self._queue: collections.deque[Message] = collections.deque(maxlen=queue_size)
        self._queue_lock = threading.RLock()  # the condition's own: `with` it costs no call
        self._queue_cond = threading.Condition(self._queue_lock)
        self._subs: tuple[Subscription, ...] = ()
        self._responders: dict[str, Callable[[Message], None]] = {}
        self._parsers: dict[tuple[int, object], object] = {}
        self._framers: dict[tuple[int, object], Framer] = {}
        self._decode_names: frozenset[str] | None = None  # None: decode every frame
        self._pins: dict[tuple[int, int], list] | None = None  # pin_sources()
        self._pin_expiry_s = PIN_EXPIRY_S
        self._decode_ids: frozenset[int] = frozenset()
        self._frames: collections.deque[bytes] | None = None
        self._n = collections.Counter[str]()
        self.last_io_error = ""
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._foreground = threading.Event()  # set: the owner of foreground() reads
        self._io_parked = threading.Event()  # set by the I/O thread once it stopped reading
        self._foreground_lock = threading.Lock()
        self._next_maintain = 0.0
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self._thread.start()

    # --- opening ---------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        url: str | Sequence[str],
        *,
        source_system: int,
        source_component: int,
        tlog_path: str | os.PathLike[str] | None = None,
        heartbeat: HeartbeatSpec | None = COMPANION_HEARTBEAT,
        heartbeat_timeout_s: float = 3.0,
        signing: SigningSpec | None = None,
        queue_size: int = 4096,
        serial_tx_buffer_bytes: int = SERIAL_TX_BUFFER_BYTES,
        send_delay_s: float = 0.0,
    ) -> Link:
        """Open one connection string, or several as one link.

        ConfigError for bad syntax or settings (nothing is opened); LinkError naming
        the string when a port is in use, a host refuses, or a device is missing or
        locked by another program. heartbeat=None sends no HEARTBEAT. Serial and pty
        endpoints send at most baud / 10 bytes/s through a transmit buffer of
        serial_tx_buffer_bytes; what does not fit is dropped (counters().tx_dropped).
        send_delay_s > 0 holds every write (heartbeats too) that many wall seconds
        before it goes out, as a slow link would (mavlink_bridge.wire.delay).
        """
        if not (math.isfinite(send_delay_s) and 0.0 <= send_delay_s <= MAX_DELAY_S):
            raise ConfigError(f"send_delay_s {send_delay_s} must be in [0, {MAX_DELAY_S:g}]")
        urls = [url] if isinstance(url, str) else list(url)
        if not urls:
            raise ConfigError("no connection string given")
        endpoints = [parse_url(u) for u in urls]
        _check_ids(source_system, source_component)
        if not (math.isfinite(heartbeat_timeout_s) and heartbeat_timeout_s > 0):
            raise ConfigError(f"heartbeat_timeout_s {heartbeat_timeout_s} must be > 0")
        if queue_size < 1:
            raise ConfigError(f"queue_size {queue_size} must be >= 1")
        tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        transports: list[Transport] = []
        try:
            for endpoint in endpoints:
                transports.append(
                    open_transport(endpoint, tx_buffer_bytes=serial_tx_buffer_bytes))
        except BaseException:
            for t in transports:
                t.close()
            if tlog is not None:
                tlog.close()
            raise
        peers = PeerTable(heartbeat_timeout_s)
        ident = (source_system, source_component)
        return cls(transports, ident, tlog, heartbeat, signing, peers, queue_size,
                   send_delay_s)

    @classmethod
    def open_server(
        cls,
        urls: Sequence[str] | None = None,
        *,
        instance: int = 0,
        source_system: int = 1,
        source_component: int = ids.MAV_COMP_ID_AUTOPILOT1,
        heartbeat: HeartbeatSpec | None = None,
        **kwargs: object,
    ) -> Link:
        """An autopilot's link: on `server_urls(instance)` unless urls are given.

        Pass the vehicle's heartbeat (px4.vehicle_heartbeat) or set it later with
        set_heartbeat(); until then none is sent. Other keywords as for open().
        """
        return cls.open(
            list(urls) if urls is not None else server_urls(instance),
            source_system=source_system,
            source_component=source_component,
            heartbeat=heartbeat,
            **kwargs,  # type: ignore[arg-type]
        )

    # --- sending -----------------------------------------------------------------------
    def send(self, msg: Message) -> None:
        """Pack a message with our ids and the next sequence number; send everywhere.

        ConfigError if a field does not fit its MAVLink type (nothing is sent).
        """
        with self._send_lock:
            self._send_locked(msg)

    def _send_locked(self, msg: Message) -> None:
        """send() with the send lock held."""
        mav = self._mav
        try:
            frame = None if mav.signing.sign_outgoing else encode_v2(
                msg, mav.seq, self.source_system, self.source_component)
            if frame is None:
                frame = msg.pack(mav)
        except (struct.error, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"cannot pack {type(msg).__name__}: {exc}") from exc
        mav.seq = (mav.seq + 1) % 256
        self._write(frame)

    def send_payload(self, msg_id: int, payload: bytes) -> bool:
        """Send a payload packed in its message's wire order (setpoints.attitude_payload)
        with our ids and the next sequence number: the frame send() sends for that
        message, without a message object (a control loop's one setpoint per step).
        False, and nothing sent, on a signed link: send() the message there."""
        if self._mav.signing.sign_outgoing:
            return False
        with self._send_lock:
            mav = self._mav
            frame = frame_v2(msg_id, payload, mav.seq, self.source_system,
                             self.source_component)
            mav.seq = (mav.seq + 1) % 256
            self._write(frame)
        return True

    def forward(self, msg: Message) -> None:
        """Send a received message's frame unchanged (its ids, sequence, signature)."""
        with self._send_lock:
            self._write(bytes(msg.get_msgbuf()))

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Frames sent inside go out together at the end, packed into as few writes of at
        most BATCH_BYTES as hold them: one datagram (and one wake-up of the receiver) per
        loop iteration instead of one per message, as PX4 packs a UDP link's messages.
        Nests; frames sent by other threads meanwhile join the batch."""
        with self._send_lock:
            self._batch_depth += 1
            if self._batch is None:
                self._batch = []
        try:
            yield
        finally:
            with self._send_lock:
                self._batch_depth -= 1
                if self._batch_depth == 0:
                    frames, self._batch = self._batch or [], None
                    self._flush(frames)

    def _flush(self, frames: list[bytes]) -> None:
        """Write frames joined into chunks of at most BATCH_BYTES (under _send_lock)."""
        chunk: list[bytes] = []
        size = 0
        for frame in frames:
            if chunk and size + len(frame) > BATCH_BYTES:
                self._write_out(b"".join(chunk), len(chunk))
                chunk, size = [], 0
            chunk.append(frame)
            size += len(frame)
        if chunk:
            self._write_out(b"".join(chunk), len(chunk))

    def _write(self, frame: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(frame, SENT_CHANNEL)
        if self._batch is not None:
            self._batch.append(frame)
        elif self._delay is not None:
            self._delay.put(frame, 1)
        else:
            self._write_now(frame, 1)

    def _write_out(self, data: bytes, frames: int) -> None:
        if self._delay is not None:
            self._delay.put(data, frames)
        else:
            self._write_now(data, frames)

    def _write_now(self, data: bytes, frames: int) -> None:
        reached = 0
        if not self._stop.is_set():
            for t in self._transports:
                reached += t.write(data, frames)
        with self._count_lock:
            self._n["sent"] += frames
            if reached == 0:
                self._n["send_failures"] += frames

    def set_source_system(self, system_id: int) -> None:
        """Send as system_id from the next message on (an onboard computer takes its
        vehicle's id once it has heard the vehicle); ConfigError outside 1..255."""
        _check_ids(system_id, self.source_component)
        with self._send_lock:
            self.source_system = system_id
            self._mav.srcSystem = system_id

    def set_heartbeat(self, spec: HeartbeatSpec | None) -> None:
        """Change what our HEARTBEAT says from the next beat on (None: stop sending)."""
        self._heartbeat = spec

    @property
    def heartbeat_spec(self) -> HeartbeatSpec | None:
        """What the periodic HEARTBEAT says (None: none is sent)."""
        return self._heartbeat

    def send_heartbeat(self, spec: HeartbeatSpec | None = None) -> None:
        """One HEARTBEAT now, besides the periodic ones: of spec, or else as
        set_heartbeat() says (nothing if neither is set)."""
        self._send_heartbeat(spec)

    def _send_heartbeat(self, given: HeartbeatSpec | None = None) -> None:
        """The periodic HEARTBEAT as set_heartbeat() says at the moment it is sent, read
        under the send lock: an owner that changes it and sends the new one at once (a
        mode change) is never followed by a beat of the old spec."""
        with self._send_lock:
            spec = self._heartbeat if given is None else given
            if spec is None:
                return
            fields = (spec.mav_type, spec.autopilot, spec.base_mode, spec.custom_mode)
            self._send_locked(ids.dialect.MAVLink_heartbeat_message(
                *fields, spec.system_status, 3))

    def time_boot_ms(self) -> int:
        """Milliseconds since this link opened (for time_boot_ms fields we send)."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    # --- receiving ---------------------------------------------------------------------
    def recv(self, timeout_s: float = 0.0) -> Message | None:
        """The next received message, waiting up to timeout_s (0: don't wait)."""
        with self._queue_cond:
            if not self._queue and timeout_s > 0:
                self._queue_cond.wait_for(lambda: bool(self._queue), timeout_s)
            return self._queue.popleft() if self._queue else None

    @contextlib.contextmanager
    def foreground(self) -> Iterator[None]:
        """Receive in the calling thread (with pump()) until the block ends; one owner at
        a time. LinkError if the I/O thread does not hand reading over within 1 s."""
        with self._foreground_lock:
            self._io_parked.clear()
            self._foreground.set()
            self._wake()
            try:
                if not self._io_parked.wait(1.0):
                    raise LinkError("the link's I/O thread did not hand over reading")
                yield
            finally:
                self._foreground.clear()
                self._wake()

    @property
    def in_foreground(self) -> bool:
        """Inside foreground(): the I/O thread does not read, pump() must."""
        return self._foreground.is_set()

    def pump(self, timeout_s: float) -> int:
        """Inside foreground(): wait up to timeout_s for data on any endpoint, read all
        of it, parse and queue it (recv/drain/subscriptions see it as from the I/O
        thread); how many messages were queued."""
        now = time.monotonic()
        if now >= self._next_maintain:
            for t in self._transports:
                t.maintain(now)
            self._next_maintain = now + _MAINTAIN_S
        fd_map = self._fd_map()
        try:
            ready, _, _ = select.select(list(fd_map), [], [], max(0.0, timeout_s))
        except (OSError, ValueError):  # an fd closed under us: the next call rebuilds
            return 0
        return self._read_ready(ready, fd_map)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"w")

    def drain(self) -> list[Message]:
        """Every message waiting now, oldest first, without waiting."""
        queue = self._queue
        if not queue:  # what comes meanwhile waits for the next call, as it would
            return []
        with self._queue_lock:
            out = list(queue)
            queue.clear()
        return out

    def set_responder(self, msg_type: str, handler: Callable[[Message], None] | None) -> None:
        """Hand every message of msg_type to handler as soon as it is parsed, in the
        thread that reads (the I/O thread, or pump()'s caller), instead of queueing it:
        for answers that must not wait for the consumer, as an autopilot's receive
        thread answers TIMESYNC. The handler must be quick and must not block; None
        removes it."""
        responders = dict(self._responders)
        if handler is None:
            responders.pop(msg_type, None)
        else:
            responders[msg_type] = handler
        self._responders = responders
        self._update_decode()

    def subscribe(self, *types: str, maxlen: int = 1024) -> Subscription:
        """A private queue of the given message types, from now until its close()."""
        sub = Subscription(self, frozenset(types), maxlen)
        with self._count_lock:
            self._subs = (*self._subs, sub)
        self._update_decode()
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._count_lock:
            self._subs = tuple(s for s in self._subs if s is not sub)
        self._update_decode()

    def pin_sources(self, expiry_s: float = PIN_EXPIRY_S) -> None:
        """From now on a system (sysid, compid) belongs to the address its first HEARTBEAT
        came from: its frames from any other endpoint or address are dropped and counted
        (`spoofed`), until the pinned address has been silent for expiry_s (a vehicle
        that reconnects from a new port is then pinned again by its next HEARTBEAT).
        Once a system is pinned, reads from addresses no pinned system uses are dropped
        unparsed: a link with pins talks to those systems only (the companion's)."""
        self._pins: dict[tuple[int, int], list] | None = {}
        self._pin_expiry_s = expiry_s

    def _foreign(self, index: int, key: object, now: float) -> bool:
        """A read from an address no pinned system uses while every pin is fresh: dropped
        unparsed and counted as spoofed (a flood from a stranger costs one check a
        datagram, not a parse)."""
        pins = self._pins
        assert pins is not None
        origin = (index, key)
        for pinned, seen in pins.values():
            if pinned == origin or now - seen > self._pin_expiry_s:
                return False
        with self._count_lock:
            self._n["spoofed"] += 1
        return True

    def _spoofed(self, msg: Message, origin: tuple[int, object], now: float) -> bool:
        """Whether msg claims a system pinned to another origin (see pin_sources)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        pin = self._pins.get(src)  # type: ignore[union-attr]
        if pin is not None and pin[0] == origin:
            pin[1] = now
            return False
        if pin is None or now - pin[1] > self._pin_expiry_s:
            if msg.get_type() == "HEARTBEAT":
                self._pins[src] = [origin, now]  # type: ignore[index]
            return False
        with self._count_lock:
            self._n["spoofed"] += 1
        return True

    def decode_only(self, names: Sequence[str] | None) -> None:
        """From now on decode only frames of these message types (None: every frame).

        The others are still framed, checksummed, counted (`received`, and `undecoded`),
        accounted to their peer, written to the .tlog and kept by keep_frames(), but
        never become a message: recv(), drain() and subscriptions do not see them.
        HEARTBEAT (the peer table needs it), the types of set_responder() handlers and
        of typed subscriptions are always decoded. A signed link decodes everything (a
        frame is believed only once its signature is checked). ConfigError for an
        unknown name.
        """
        self._decode_names = None if names is None else frozenset(names)
        for name in self._decode_names or ():
            ids.message_id(name)
        self._update_decode()

    def _update_decode(self) -> None:
        names = self._decode_names
        if names is None:
            return
        always = {"HEARTBEAT", *self._responders}
        for sub in self._subs:
            always.update(sub.types)
        wanted = frozenset(ids.message_id(n) for n in names | always
                           if hasattr(ids.dialect, f"MAVLINK_MSG_ID_{n}"))
        self._decode_ids = wanted
        for framer in list(self._framers.values()):
            framer.wanted = wanted

    def keep_frames(self, maxlen: int | None) -> None:
        """Keep the raw bytes of every good frame received (decoded or not), oldest first,
        for drain_frames(); None stops. A consumer that republishes everything (the
        Zenoh relay's child decodes them) then costs this process no decoding."""
        self._frames = None if maxlen is None else collections.deque(maxlen=maxlen)

    def drain_frames(self) -> list[bytes]:
        """Every frame kept by keep_frames() since the last call, oldest first."""
        frames = self._frames
        if not frames:
            return []
        return [frames.popleft() for _ in range(len(frames))]  # safe against the I/O thread

    # --- state -------------------------------------------------------------------------
    def counters(self) -> LinkCounters:
        lost, gaps = self._peers.totals()
        with self._count_lock:
            n = dict(self._n)
        return LinkCounters(
            received=n.get("received", 0),
            sent=n.get("sent", 0),
            bad_crc=n.get("bad_crc", 0),
            bad_signature=n.get("bad_signature", 0),
            bad_data=n.get("bad_data", 0),
            lost=lost,
            gaps=gaps,
            dropped=n.get("dropped", 0),
            send_failures=n.get("send_failures", 0),
            io_errors=n.get("io_errors", 0),
            tx_dropped=sum(t.tx_dropped for t in self._transports),
            undecoded=n.get("undecoded", 0),
            spoofed=n.get("spoofed", 0),
            tcp_dropped=sum(t.tcp_dropped for t in self._transports),
            tcp_closed=sum(t.tcp_closed for t in self._transports),
        )

    @property
    def heartbeat_timeout_s(self) -> float:
        return self._peers.heartbeat_timeout_s

    def peers(self) -> list[PeerInfo]:
        """Every (system, component) heard so far, alive or not."""
        return self._peers.all()

    def peer(self, system_id: int, component_id: int) -> PeerInfo | None:
        return self._peers.get((system_id, component_id))

    def peer_alive(self, system_id: int, component_id: int) -> bool:
        """True while that peer's last HEARTBEAT is younger than heartbeat_timeout_s."""
        info = self._peers.get((system_id, component_id))
        return info is not None and info.alive

    @property
    def urls(self) -> tuple[str, ...]:
        return tuple(t.endpoint.url for t in self._transports)

    def local_address(self, index: int = 0) -> tuple[str, int] | None:
        """(host, port) the index-th endpoint is bound to (to learn a port-0 bind)."""
        return self._transports[index].local_address

    def capacity_Bps(self, index: int = 0) -> float | None:
        """Bytes/s each direction of the index-th endpoint carries: baud / 10 for a
        serial or pty endpoint (8N1), None for UDP and TCP (not rate-limited here)."""
        return self._transports[index].capacity_Bps

    def capacities_Bps(self) -> tuple[float | None, ...]:
        """capacity_Bps of every endpoint, in the order opened."""
        return tuple(t.capacity_Bps for t in self._transports)

    def connected(self, index: int = 0) -> bool:
        """False while the index-th endpoint (tcp client, serial) is down and retried."""
        return self._transports[index].connected

    # --- the I/O thread ----------------------------------------------------------------
    def _run(self) -> None:
        now = time.monotonic()
        next_beat, next_flush = now, now + 1.0
        while not self._stop.is_set():
            try:
                parked = self._foreground.is_set()  # its owner reads and maintains
                if parked:
                    self._io_parked.set()
                next_beat = self._cycle(next_beat, read=not parked)
                now = time.monotonic()
                if not parked:
                    for t in self._transports:
                        t.maintain(now)
                if self._tlog is not None and now >= next_flush:
                    self._tlog.flush()
                    next_flush = now + 1.0
            except Exception as exc:  # keep the link alive; the error is counted and kept
                self.last_io_error = f"{type(exc).__name__}: {exc}"
                with self._count_lock:
                    self._n["io_errors"] += 1
                time.sleep(0.01)

    def _fd_map(self) -> dict[int, int]:
        """Every endpoint's file descriptors -> the endpoint's index."""
        transports = self._transports
        if len(transports) == 1:  # the usual link: one endpoint
            return dict.fromkeys(transports[0].fds(), 0)
        return {fd: i for i, t in enumerate(transports) for fd in t.fds()}

    def _read_ready(self, ready: list[int], fd_map: dict[int, int]) -> int:
        """Read, parse and queue what waits on the ready endpoint fds; messages queued."""
        queued = 0
        for fd in ready:
            index = fd_map.get(fd)
            if index is not None:
                for key, data in self._transports[index].read(fd):
                    queued += self._feed(index, key, data)
        return queued

    def _cycle(self, next_beat: float, *, read: bool = True) -> float:
        """One wait of the I/O thread: reading the endpoints (unless a foreground()
        owner does), and the heartbeat when due."""
        fd_map = self._fd_map() if read else {}
        spec = self._heartbeat
        wait = _MAX_WAIT_S
        if spec is not None:
            wait = min(wait, max(0.0, next_beat - time.monotonic()))
        try:
            ready, _, _ = select.select([self._wake_r, *fd_map], [], [], wait)
        except (OSError, ValueError):  # an fd closed under us: rebuild the map
            ready = []
        if self._wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 64)
        self._read_ready(ready, fd_map)
        now = time.monotonic()
        if spec is not None and now >= next_beat:
            self._send_heartbeat()
            next_beat = max(next_beat + spec.period_s, now)
        return next_beat

    def _parser(self, index: int, key: object) -> object:
        """One pymavlink parser per stream (TCP client, UDP peer address, serial port)."""
        parser = self._parsers.get((index, key))
        if parser is None:
            if len(self._parsers) >= _MAX_PARSERS:
                self._parsers.pop(next(iter(self._parsers)))
            parser = ids.dialect.MAVLink(None, self.source_system, self.source_component)
            parser.robust_parsing = True
            if self._signing is not None:
                apply_signing(self._signing, parser, outgoing=False)
            self._parsers[(index, key)] = parser
        return parser

    def _feed(self, index: int, key: object, data: bytes) -> int:
        """Parse one read and queue its messages; how many were queued. The counters,
        the queue and each subscription are updated once per read, not per message."""
        arrived_s, arrived_perf_s = time.time(), time.perf_counter()
        if self._pins and self._foreign(index, key, arrived_perf_s):
            return 0
        tlog, framed = self._tlog, self._decode_names is not None and self._signing is None
        if framed:  # accounted and logged there, every frame in order
            msgs = self._frame(index, key, data)
            tlog = None
        else:
            msgs = self._parser(index, key).parse_buffer(data) or []  # type: ignore[attr-defined]
            if self._frames is not None:
                self._frames.extend(bytes(m.get_msgbuf()) for m in msgs
                                    if m.get_type() != "BAD_DATA")
        if not msgs:
            return 0
        endpoint = self._endpoint_urls[index]
        pins, origin = self._pins, (index, key)
        responders, peers = self._responders, self._peers
        out: list[Message] = []
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self._count_bad(str(msg.reason))
                continue
            if pins is not None:
                header = msg._header
                pin = pins.get((header.srcSystem, header.srcComponent))
                if pin is not None and pin[0] == origin:  # its pinned address: fresh
                    pin[1] = arrived_perf_s
                elif self._spoofed(msg, origin, arrived_perf_s):
                    continue
            # arrival stamps: _timestamp as pymavlink's own mavfile sets it (wall clock),
            # rx_perf_s for latencies measured from arrival, not from when it was read
            msg._timestamp = arrived_s
            msg.rx_perf_s = arrived_perf_s
            if not framed:
                system_id, component_id, seq, _ = message_source(msg)
                peers.account((system_id, component_id), seq, endpoint)
                if tlog is not None:
                    tlog.write(bytes(msg.get_msgbuf()), min(index, SENT_CHANNEL - 1))
            if kind == "HEARTBEAT":
                peers.heartbeat((msg.get_srcSystem(), msg.get_srcComponent()),
                                msg.type, msg.autopilot)
            responder = responders.get(kind) if responders else None
            if responder is not None:
                with self._count_lock:
                    self._n["received"] += 1
                responder(msg)
                continue
            out.append(msg)
        if not out:
            return 0
        queue = self._queue
        with self._queue_lock:
            dropped = max(0, len(queue) + len(out) - queue.maxlen)  # type: ignore[operator]
            queue.extend(out)
            self._queue_cond.notify()
        with self._count_lock:
            self._n["received"] += len(out)
            if dropped:
                self._n["dropped"] += dropped
        for sub in self._subs:
            if not sub.paused:
                sub._offer_many(out)
        return len(out)

    def _frame(self, index: int, key: object, data: bytes) -> list[Message]:
        """decode_only(): the decoded messages of one read. Every good frame is accounted
        to its peer, logged and kept here, in order; the undecoded ones also counted
        (mavlink_bridge.wire.framing)."""
        framer = self._framers.get((index, key))
        if framer is None:
            if len(self._framers) >= _MAX_PARSERS:
                self._framers.pop(next(iter(self._framers)))
            framer = Framer(self._parser(index, key), self._decode_ids)
            self._framers[(index, key)] = framer
        msgs: list[Message] = []
        sources: list[tuple[tuple[int, int], int]] = []
        frames, tlog = self._frames, self._tlog
        channel = min(index, SENT_CHANNEL - 1)
        for msg_id, frame, msg in framer.feed(data):
            if msg_id == "bad":
                self._count_bad(frame)  # type: ignore[arg-type]
                continue
            if frames is not None:
                frames.append(frame)  # type: ignore[arg-type]
            if tlog is not None:
                tlog.write(frame, channel)  # type: ignore[arg-type]
            if frame[0] == 0xFD:  # type: ignore[index]
                sources.append(((frame[5], frame[6]), frame[4]))  # type: ignore[index]
            else:
                sources.append(((frame[3], frame[4]), frame[2]))  # type: ignore[index]
            if msg is not None:
                msgs.append(msg)
        if sources:
            self._peers.account_many(sources, self._endpoint_urls[index])
            skipped = len(sources) - len(msgs)
            if skipped:
                with self._count_lock:
                    self._n["received"] += skipped
                    self._n["undecoded"] += skipped
        return msgs

    def _count_bad(self, reason: str) -> None:
        if "CRC" in reason:
            kind = "bad_crc"
        elif "signature" in reason:
            kind = "bad_signature"
        else:
            kind = "bad_data"
        with self._count_lock:
            self._n[kind] += 1

    # --- closing -----------------------------------------------------------------------
    def close(self) -> None:
        """Stop the I/O thread, close every endpoint and the tlog. Safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake()
        self._thread.join(timeout=2.0)
        if self._delay is not None:
            self._delay.close()
        with self._send_lock:
            for t in self._transports:
                t.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._tlog is not None:
            self._tlog.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
