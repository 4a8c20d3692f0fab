"""MAVLink frames cut from a byte stream, decoded only when someone reads them.

pymavlink's parser decodes every frame it finds: header, checksum, payload unpacking,
field reordering and a message object, some tens of microseconds each in CPython. A
companion reads a few message types of the dozen an autopilot streams; `Framer` cuts
the frames itself (MAVLink 1 and 2, unsigned), checks the checksum of every one (so bad
frames are counted as before and the stream resynchronises after noise), and hands only
the frames whose id is in `wanted` to pymavlink's own decode: those messages are the
very objects pymavlink's parser would have made. Signed links are not for it: a
signature must be checked before anything of a frame is believed (mavlink_bridge.wire.link
then keeps pymavlink's parser); on an unsigned link a signed frame is taken unchecked,
as pymavlink takes it.

`encode_v2` is the other direction: the unsigned MAVLink 2 frame pymavlink's
`msg.pack(mav)` makes, byte for byte, without its generic steps (a header object, a
byte-by-byte trim of trailing zeros, a checksum object); `frame_v2` frames a payload
already packed in the message's wire order, for a sender that packs its one setpoint
per control step from values, without a message object (Link.send_payload).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Iterator

from mavlink_bridge.core import ids
from mavlink_bridge.core.messages import Message

try:  # pymavlink uses the same when it is installed
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - fastcrc is a dependency of pymavlink's fast path
    _crc16 = None

_V2, _V1 = 0xFD, 0xFE
_V2_BYTE, _V1_BYTE = bytes((_V2,)), bytes((_V1,))
_SIGNED = 0x01
_MAX_BUFFER = 1 << 16
_CRC_EXTRA = {msg_id: cls.crc_extra for msg_id, cls in ids.dialect.mavlink_map.items()}
_EXTRA_BYTE = {msg_id: bytes((extra,)) for msg_id, extra in _CRC_EXTRA.items()}


def _plain(cls: type) -> bool:
    """No arrays and no strings: pymavlink's decode is then unpack, reorder, construct."""
    return sum(cls.lengths) == len(cls.lengths) and "char" not in cls.fieldtypes


def _template(cls: type) -> dict[str, object]:
    """The attributes pymavlink's constructor gives every message of cls but its fields
    (and the header, buffer, payload and checksum that decode sets)."""
    made = vars(cls(*[0] * len(cls.fieldnames)))
    return {k: v for k, v in made.items() if k.startswith("_")}


def _reorder(order: list[int]) -> Callable[[tuple], tuple]:
    """The unpacked wire-order values in the message's field order (one C call)."""
    if len(order) < 2:  # itemgetter of one index gives the value, of none it fails
        return lambda t: tuple(t[i] for i in order)
    return operator.itemgetter(*order)


_PLAIN = {msg_id: (cls, cls.unpacker, _reorder(cls.orders), cls.unpacker.size,
                   tuple(cls.fieldnames), _template(cls))
          for msg_id, cls in ids.dialect.mavlink_map.items() if _plain(cls)}
_Header = ids.dialect.MAVLink_header
_new = object.__new__


def decode_plain(frame: bytes, msg_id: int) -> Message:
    """pymavlink's MAVLink.decode of an unsigned MAVLink 2 frame of a _PLAIN message,
    without its generic steps: the same object, field for field (MAVError on a bad
    checksum, as pymavlink)."""
    cls, unpacker, order, size, names, template = _PLAIN[msg_id]
    crc = frame[-2] | frame[-1] << 8
    if _crc(frame[1:-2] + _EXTRA_BYTE[msg_id]) != crc:
        raise ids.dialect.MAVError(f"invalid MAVLink CRC in msgID {msg_id} 0x{crc:04x}")
    payload = frame[10:-2]
    if len(payload) != size:  # MAVLink 2 trims trailing zeros; longer: extensions unknown
        payload = (payload + bytes(size - len(payload)))[:size]
    t = unpacker.unpack(payload)
    msg = _new(cls)  # what cls(*fields) makes, without its two layers of __init__
    fields = msg.__dict__
    fields.update(template)
    fields.update(zip(names, order(t)))
    fields["_msgbuf"] = buf = bytearray(frame)
    fields["_payload"] = buf[6:-2]  # pymavlink's own slice (from byte 6, for MAVLink 1)
    fields["_crc"] = crc
    fields["_header"] = _Header(msg_id, frame[2], frame[3], frame[1], frame[4], frame[5],
                                frame[6])
    return msg


def _x25(data: bytes) -> int:  # pragma: no cover - without fastcrc
    return ids.dialect.x25crc(data).crc


_crc: Callable[[bytes], int] = _crc16 if _crc16 is not None else _x25
"""The X.25 checksum of MAVLink (fastcrc's C function itself where installed)."""


class Framer:
    """One stream's frames (a UDP peer, a TCP connection, a serial port).

    feed(data) yields, per frame in order: (msg_id, frame, message), the message being
    pymavlink's decode when msg_id is wanted (None otherwise); and ("bad", reason,
    None) for a bad checksum or bytes that are no frame, as pymavlink's BAD_DATA
    reasons ("invalid MAVLink CRC", "Bad prefix").
    """

    def __init__(self, parser: object, wanted: frozenset[int]) -> None:
        self._parser = parser
        self.wanted = wanted
        self._buf = b""

    def feed(self, data: bytes) -> Iterator[tuple[int | str, bytes | str, Message | None]]:
        buf = self._buf + data if self._buf else data
        n, i = len(buf), 0
        wanted, decode = self.wanted, self._parser.decode  # type: ignore[attr-defined]
        while i < n:
            magic = buf[i]
            if magic == _V2:
                if n - i < 10:
                    break
                # a signed frame on a link without a key: accepted unchecked, as pymavlink
                sig = 13 if buf[i + 2] & _SIGNED else 0
                end = i + 12 + buf[i + 1] + sig
                msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            elif magic == _V1:
                if n - i < 6:
                    break
                end = i + 8 + buf[i + 1]
                msg_id, sig = buf[i + 5], 0
            else:  # noise: on to the next byte that may start a frame (found in C)
                v2, v1 = buf.find(_V2_BYTE, i + 1), buf.find(_V1_BYTE, i + 1)
                j = min(v2, v1) if v2 >= 0 and v1 >= 0 else max(v2, v1)
                yield "bad", "Bad prefix", None
                i = n if j < 0 else j
                continue
            if end > n:
                break
            frame = buf[i:end]
            i = end
            if msg_id in wanted:
                try:
                    if magic == _V2 and not sig and msg_id in _PLAIN:
                        yield msg_id, frame, decode_plain(frame, msg_id)
                    else:
                        yield msg_id, frame, decode(bytearray(frame))
                except ids.dialect.MAVError as exc:
                    yield "bad", str(exc), None
                continue
            extra = _CRC_EXTRA.get(msg_id)
            crc_at = len(frame) - 2 - sig
            if extra is not None and _crc(frame[1:crc_at] + bytes((extra,))) != (
                    frame[crc_at] | frame[crc_at + 1] << 8):
                yield "bad", f"invalid MAVLink CRC in msgID {msg_id}", None
                continue
            yield msg_id, frame, None
        rest = buf[i:]
        self._buf = rest[-_MAX_BUFFER:] if len(rest) > _MAX_BUFFER else rest


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC_TAIL = struct.Struct("<H")
_PackPlan = tuple[Callable[[object], tuple], frozenset[int], struct.Struct, int]
_PACK_PLANS: dict[type, _PackPlan | None] = {}


def _pack_plan(cls: type) -> _PackPlan | None:
    """How to pack cls's payload: its fields in wire order, which of them are arrays,
    its struct and id; None for messages with text fields (packed by pymavlink)."""
    if any("char" in t for t in cls.fieldtypes) or not cls.ordered_fieldnames:
        return None
    arrays = frozenset(i for i, n in enumerate(cls.array_lengths) if n)
    names = cls.ordered_fieldnames
    getter = operator.attrgetter(*names)
    if len(names) == 1:  # attrgetter of one name gives the value, not a 1-tuple
        one = getter
        getter = lambda msg: (one(msg),)  # noqa: E731
    return getter, arrays, cls.unpacker, cls.id


def encode_v2(msg: Message, seq: int, system_id: int, component_id: int) -> bytes | None:
    """The unsigned MAVLink 2 frame of msg with these ids and sequence number, as
    pymavlink's pack makes it; None for a message it does not cover (text fields).
    struct.error / TypeError for a field that does not fit, as pymavlink's pack."""
    cls = type(msg)
    plan = _PACK_PLANS.get(cls, False)
    if plan is False:
        plan = _PACK_PLANS[cls] = _pack_plan(cls)
    if plan is None:
        return None
    getter, arrays, packer, msg_id = plan
    values = getter(msg)
    if arrays:
        flat: list[object] = []
        for i, value in enumerate(values):
            if i in arrays:
                flat.extend(value)
            else:
                flat.append(value)
        values = flat
    return frame_v2(msg_id, packer.pack(*values), seq, system_id, component_id)


def frame_v2(msg_id: int, payload: bytes, seq: int, system_id: int, component_id: int
             ) -> bytes:
    """The unsigned MAVLink 2 frame of a payload packed in its message's wire order (the
    bytes of pymavlink's `cls.unpacker.pack(...)`, untrimmed), as pymavlink's pack makes it:
    trailing zeros trimmed, header, checksum with the message's CRC_EXTRA."""
    payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 trims trailing zeros
    frame = _HEADER_V2.pack(_V2, len(payload), 0, 0, seq, system_id, component_id,
                            msg_id & 0xFFFF, msg_id >> 16) + payload
    return frame + _CRC_TAIL.pack(_crc(frame[1:] + _EXTRA_BYTE[msg_id]))


def frame_message_id(frame: bytes) -> int | None:
    """The message id of one raw MAVLink 1 or 2 frame (None if it is not one)."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None
