"""Connection strings and the byte transports behind them (no MAVLink framing here).

Accepted strings (pymavlink / MAVProxy spellings, plus MAVSDK's URL spellings):

    udpin:HOST:PORT      listen; reply to every address heard from  (udp:, udp://, udpin://)
    udpout:HOST:PORT     send to HOST:PORT; replies arrive on the same socket (udpout://)
    tcp:HOST:PORT        connect; reconnect every second after the peer closes (tcp://,
                         tcpout://)
    tcpin:HOST:PORT      listen; serve any number of clients at once (tcpin://)
    DEVICE,BAUD          serial port (also DEVICE:BAUD, serial:DEVICE:BAUD,
                         serial://DEVICE:BAUD; DEVICE alone means 115200 baud)
    pty:BAUD             a new pseudo-terminal pair: we hold its master end, the other
                         program opens the slave device (Link.urls shows its path) as
                         it would open a UART; BAUD (default 115200) sets the pacing

An empty HOST means 0.0.0.0 for the listening kinds. Port 0 for udpin/tcpin binds a
free port (see `Transport.local_address`). Framing, CRC and signing stay pymavlink's:
these classes move bytes only. They are written here rather than taken from
pymavlink's mavutil because mavutil's tcpin serves one client and never accepts again
after it leaves, its tcp client prints to stdout and spins on EOF, and it parses
DEVICE:BAUD as UDP. Serial ports (mavlink_bridge.wire.uart) are opened with pyserial and
paced at baud / 10 bytes/s as a real UART sends.

No write ever waits for a TCP peer (`StreamOut`): a write the peer's socket cannot take
now is dropped whole for that peer and counted (`tcp_dropped`), as PX4 skips a message
its link's buffer has no room for; the tail of a write the socket took only part of is
kept and goes out first (a frame is never cut). A peer that has taken nothing for
STALL_CLOSE_S is closed (`tcp_closed`, one log line). The other peers, and the other
endpoints of the link, never wait for it.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import re
import socket
import time
from dataclasses import dataclass

from mavlink_bridge.core.errors import ConfigError, LinkError

SCHEMES = ("udpin", "udpout", "tcp", "tcpin", "serial", "pty")
_ALIASES = {"udp": "udpin", "tcpout": "tcp"}
_USAGE = ("expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
          "DEVICE,BAUD or pty:BAUD")
DEFAULT_BAUD = 115200
RECONNECT_INTERVAL_S = 1.0
STALL_CLOSE_S = 3.0
"""Wall seconds a TCP peer may take nothing (every write to it dropped) before it is
closed: a ground station that stopped reading, not one that reads slowly."""
TCP_SNDBUF_BYTES = 1 << 15
"""Kernel send buffer asked for each TCP peer (Linux doubles it: 64 KiB, a second or two
of telemetry). Without it Linux lets one grow to megabytes: a peer that stops reading
would then take half a minute of stale telemetry before anything is dropped for it.
64 KiB still fills a 10 Mbit/s link at 50 ms of round trip."""
SERIAL_TX_BUFFER_BYTES = 512
"""Default transmit buffer of a paced serial endpoint (mavlink_bridge.wire.uart)."""
MAX_BAUD = 20_000_000
_MAX_UDP_CLIENTS = 64
_READ_CHUNK = 65536
_UDP_RCVBUF = 1 << 20
log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A validated connection string. `url` gives it back in canonical form."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def url(self) -> str:
        if self.scheme == "serial":
            return f"{self.device},{self.baud}"
        if self.scheme == "pty":  # the device is the slave's path, once opened
            return f"pty:{self.device},{self.baud}" if self.device else f"pty:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Check a connection string's syntax, without opening anything (ConfigError)."""
    if not isinstance(url, str) or not url.strip():
        raise ConfigError(f"empty connection string {url!r}; {_USAGE}")
    text = url.strip()
    m = re.match(r"^([a-z]+):(?://)?(.*)$", text)
    if m is None:
        return _parse_serial(text, url)
    scheme, rest = _ALIASES.get(m.group(1), m.group(1)), m.group(2)
    if scheme == "serial":
        return _parse_serial(rest, url)
    if scheme == "pty":
        if rest and not (rest.isdigit() and 0 < int(rest) <= MAX_BAUD):
            raise ConfigError(f"baud rate {rest!r} of connection string {url!r} is not a "
                              f"number in 1..{MAX_BAUD}")
        return Endpoint("pty", baud=int(rest) if rest else DEFAULT_BAUD)
    if scheme not in SCHEMES:
        raise ConfigError(f"unknown scheme {m.group(1)!r} in connection string {url!r}; {_USAGE}")
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise ConfigError(f"connection string {url!r} needs HOST:PORT; {_USAGE}")
    listening = scheme in ("udpin", "tcpin")
    if not host:
        if not listening:
            raise ConfigError(f"connection string {url!r} needs a host")
        host = "0.0.0.0"
    if not re.fullmatch(r"[0-9]{1,5}", port_text):
        raise ConfigError(f"port {port_text!r} of connection string {url!r} is not a number")
    port = int(port_text)
    if port > 65535 or (port == 0 and not listening):
        raise ConfigError(f"port {port} of connection string {url!r} is out of range 1..65535")
    return Endpoint(scheme, host=host, port=port)


def _parse_serial(spec: str, url: str) -> Endpoint:
    device, baud_text = spec, ""
    for sep in (",", ":"):
        head, found, tail = spec.rpartition(sep)
        if found:
            device, baud_text = head, tail
            break
    if not device:
        raise ConfigError(f"serial connection string {url!r} needs a device; {_USAGE}")
    baud = DEFAULT_BAUD
    if baud_text:
        if not baud_text.isdigit() or not 0 < int(baud_text) <= MAX_BAUD:
            raise ConfigError(
                f"baud rate {baud_text!r} of connection string {url!r} is not a number "
                f"in 1..{MAX_BAUD}"
            )
        baud = int(baud_text)
    return Endpoint("serial", device=device, baud=baud)


def _resolve(endpoint: Endpoint) -> tuple[str, int]:
    try:
        return socket.gethostbyname(endpoint.host), endpoint.port
    except OSError as exc:
        raise LinkError(f"cannot resolve host {endpoint.host!r} of {endpoint.url}: {exc}") from exc


class Transport:
    """Moves bytes for one connection string; all methods are non-blocking.

    `read(fd)` is called by the link's I/O thread only; `write` by any thread under
    the link's send lock. Each readable chunk comes with a source key, so the link can
    keep one MAVLink parser per stream (a TCP client, a UDP peer address).
    """

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint

    def fds(self) -> list[int]:
        return []

    def read(self, fd: int) -> list[tuple[object, bytes]]:
        return []

    def write(self, buf: bytes, frames: int = 1) -> int:
        """Send to every current peer (buf holds `frames` whole frames); returns how
        many peers got it."""
        return 0

    def maintain(self, now_s: float) -> None:
        """Periodic upkeep (reconnecting); called by the I/O thread."""

    def close(self) -> None:
        """Release the socket or device."""

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    @property
    def connected(self) -> bool:
        """False while a tcp client or serial port is down and being reopened."""
        return True

    @property
    def capacity_Bps(self) -> float | None:
        """Bytes per second each direction carries (a serial port: baud / 10); None if
        not rate-limited (UDP, TCP)."""
        return None

    @property
    def tx_dropped(self) -> int:
        """Frames dropped because a paced endpoint's transmit buffer was full."""
        return 0

    @property
    def tcp_dropped(self) -> int:
        """Frames not sent to a TCP peer whose socket could take no more."""
        return 0

    @property
    def tcp_closed(self) -> int:
        """TCP peers closed after STALL_CLOSE_S of taking nothing."""
        return 0


class UdpTransport(Transport):
    """udpin (bind, answer every sender) or udpout (send to one address, hear replies)."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        address = _resolve(endpoint)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        with contextlib.suppress(OSError):  # room for bursts (a sped-up emulator); capped by
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RCVBUF)  # rmem_max
        self.clients: dict[tuple[str, int], float] = {}
        self.destination: tuple[str, int] | None = None
        try:
            if endpoint.scheme == "udpin":
                self.sock.bind(address)
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.destination = address
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"cannot open {endpoint.url}: {exc.strerror or exc}") from exc

    def fds(self) -> list[int]:
        return [self.sock.fileno()]

    def read(self, fd: int) -> list[tuple[object, bytes]]:
        chunks: list[tuple[object, bytes]] = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(_READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                    break
                raise
            if self.destination is None:  # udpin: remember who sent, newest last
                clients = self.clients
                clients[addr] = time.monotonic()
                if len(clients) > _MAX_UDP_CLIENTS:
                    del clients[min(clients, key=clients.__getitem__)]
            chunks.append((addr, data))
        return chunks

    def write(self, buf: bytes, frames: int = 1) -> int:
        if self.destination is not None:  # udpout: one address
            try:
                self.sock.sendto(buf, self.destination)
            except OSError:
                return 0
            return 1
        sent = 0
        for addr in list(self.clients):
            try:
                self.sock.sendto(buf, addr)
                sent += 1
            except OSError:
                continue
        return sent

    def close(self) -> None:
        self.sock.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        with contextlib.suppress(OSError):
            return self.sock.getsockname()
        return None


class StreamOut:
    """What is sent to one TCP peer, without ever waiting for it (non-blocking socket).

    A write goes out whole, or its tail (what the socket did not take) is kept and sent
    before anything else; a write that finds the socket full, or the tail still
    waiting, is dropped whole and its frames counted. So at most one write's tail is
    held, and the peer only ever receives whole frames. `stalled` once the peer has
    taken nothing for stall_close_s.
    """

    __slots__ = ("dropped", "full_since", "name", "pending", "sock", "stall_close_s")

    def __init__(self, sock: socket.socket, name: str,
                 stall_close_s: float = STALL_CLOSE_S) -> None:
        self.sock, self.name, self.stall_close_s = sock, name, stall_close_s
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, TCP_SNDBUF_BYTES)
        self.pending = b""
        self.dropped = 0
        self.full_since: float | None = None
        """time.monotonic() of the first write dropped since one was taken."""

    def write(self, buf: bytes, frames: int) -> bool | None:
        """True when taken (sent, or its tail kept), False when dropped, None when the
        socket failed or the peer has stalled for stall_close_s (close it)."""
        try:
            if self.pending:
                self.pending = self.pending[self.sock.send(self.pending):]
            if not self.pending:
                n = self.sock.send(buf)
                if n < len(buf):
                    self.pending = buf[n:]
                self.full_since = None
                return True
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            return None
        self.dropped += frames
        now = time.monotonic()
        if self.full_since is None:
            self.full_since = now
        return False if now - self.full_since < self.stall_close_s else None

    @property
    def stalled(self) -> bool:
        """Taking nothing for stall_close_s (so far, as of the last write)."""
        since = self.full_since
        return since is not None and time.monotonic() - since >= self.stall_close_s

    def close_line(self, url: str) -> str:
        """The log line of closing a stalled peer."""
        return (f"{url}: closed {self.name}: it took nothing for {self.stall_close_s:g} s "
                f"(not reading); {self.dropped} frames dropped for it, the other peers "
                "were not held up")


def _peer_name(sock: socket.socket) -> str:
    with contextlib.suppress(OSError):
        host, port = sock.getpeername()[:2]
        return f"{host}:{port}"
    return "a client"


def _recv_stream(sock: socket.socket) -> bytes | None:
    """Bytes waiting on a stream socket; b'' if none yet, None when the peer has gone."""
    try:
        data = sock.recv(_READ_CHUNK)
    except (BlockingIOError, InterruptedError):
        return b""
    except OSError:
        return None
    return data or None


class TcpClientTransport(Transport):
    """tcp:HOST:PORT - connects at open (LinkError if refused), reconnects after EOF."""

    def __init__(self, endpoint: Endpoint, connect_timeout_s: float = 2.0,
                 stall_close_s: float = STALL_CLOSE_S) -> None:
        super().__init__(endpoint)
        self.address = _resolve(endpoint)
        self.connect_timeout_s, self.stall_close_s = connect_timeout_s, stall_close_s
        self.sock: socket.socket | None = None
        self.out: StreamOut | None = None
        self.broken = False
        self.next_attempt_s = 0.0
        self._dropped = self._closed = 0
        try:
            self._connect(connect_timeout_s)
        except OSError as exc:
            raise LinkError(f"cannot connect {endpoint.url}: {exc.strerror or exc}") from exc

    def _connect(self, timeout_s: float) -> None:
        sock = socket.create_connection(self.address, timeout=timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.out = StreamOut(sock, f"the server {self.endpoint.host}:{self.endpoint.port}",
                             self.stall_close_s)
        self.sock, self.broken = sock, False

    def _drop(self) -> None:
        out = self.out
        if out is not None:
            self._dropped += out.dropped
            if out.stalled:
                self._closed += 1
                log.warning("%s (reconnecting)", out.close_line(self.endpoint.url))
        if self.sock is not None:
            self.sock.close()
        self.sock, self.out = None, None
        self.next_attempt_s = time.monotonic() + RECONNECT_INTERVAL_S

    def fds(self) -> list[int]:
        return [self.sock.fileno()] if self.sock is not None else []

    def read(self, fd: int) -> list[tuple[object, bytes]]:
        if self.sock is None:
            return []
        data = _recv_stream(self.sock)
        if data is None:
            self._drop()
            return []
        return [(self.sock.fileno(), data)] if data else []

    def write(self, buf: bytes, frames: int = 1) -> int:
        out = self.out
        if out is None or self.broken:
            return 0
        taken = out.write(buf, frames)
        if taken is None:
            self.broken = True  # closed (and reopened) by the I/O thread in maintain()
        return 1 if taken else 0

    def maintain(self, now_s: float) -> None:
        if self.broken and self.sock is not None:
            self._drop()
        if self.sock is None and now_s >= self.next_attempt_s:
            try:
                self._connect(min(self.connect_timeout_s, 0.2))
            except OSError:
                self.next_attempt_s = now_s + RECONNECT_INTERVAL_S

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    @property
    def connected(self) -> bool:
        return self.sock is not None

    @property
    def tcp_dropped(self) -> int:
        out = self.out
        return self._dropped + (out.dropped if out is not None else 0)

    @property
    def tcp_closed(self) -> int:
        return self._closed


class TcpServerTransport(Transport):
    """tcpin:HOST:PORT - listens; every accepted client gets every frame we send."""

    def __init__(self, endpoint: Endpoint, stall_close_s: float = STALL_CLOSE_S) -> None:
        super().__init__(endpoint)
        address = _resolve(endpoint)
        self.stall_close_s = stall_close_s
        self._dropped = self._closed = 0
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind(address)
            self.listener.listen(8)
        except OSError as exc:
            self.listener.close()
            raise LinkError(f"cannot open {endpoint.url}: {exc.strerror or exc}") from exc
        self.listener.setblocking(False)
        # Replaced, never mutated, and only by the I/O thread: writers iterate a snapshot.
        self.clients: dict[int, StreamOut] = {}
        self.dead: set[int] = set()

    def fds(self) -> list[int]:
        return [self.listener.fileno(), *self.clients]

    def read(self, fd: int) -> list[tuple[object, bytes]]:
        if fd == self.listener.fileno():
            self._accept()
            return []
        out = self.clients.get(fd)
        if out is None:
            return []
        data = _recv_stream(out.sock)
        if data is None:
            self._remove(fd)
            return []
        return [(fd, data)] if data else []

    def _accept(self) -> None:
        try:
            sock, _ = self.listener.accept()
        except OSError:
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        out = StreamOut(sock, f"client {_peer_name(sock)}", self.stall_close_s)
        self.clients = {**self.clients, sock.fileno(): out}

    def _remove(self, fd: int) -> None:
        out = self.clients.get(fd)
        self.clients = {k: v for k, v in self.clients.items() if k != fd}
        if out is not None:
            self._dropped += out.dropped
            if out.stalled:
                self._closed += 1
                log.warning("%s", out.close_line(self.endpoint.url))
            out.sock.close()

    def write(self, buf: bytes, frames: int = 1) -> int:
        sent = 0
        for fd, out in self.clients.items():
            if fd in self.dead:
                continue
            taken = out.write(buf, frames)
            if taken:
                sent += 1
            elif taken is None:
                self.dead.add(fd)  # closed by the I/O thread in maintain()
        return sent

    def maintain(self, now_s: float) -> None:
        for fd in list(self.dead):
            self._remove(fd)
            self.dead.discard(fd)

    def close(self) -> None:
        for out in self.clients.values():
            out.sock.close()
        self.clients = {}
        self.listener.close()

    @property
    def tcp_dropped(self) -> int:
        return self._dropped + sum(out.dropped for out in self.clients.values())

    @property
    def tcp_closed(self) -> int:
        return self._closed

    @property
    def local_address(self) -> tuple[str, int] | None:
        with contextlib.suppress(OSError):
            return self.listener.getsockname()
        return None
