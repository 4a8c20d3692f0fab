"""The message-id filter in front of pymavlink's decode (mavlink_bridge.wire.framing and
Link.decode_only): undecoded frames are counted, decoded ones are pymavlink's own."""

from __future__ import annotations

import itertools
import random

import pytest

from mavlink_bridge.core import ids
from mavlink_bridge.core.vocabulary import VehicleState
from mavlink_bridge.dialects.telemetry import telemetry_messages
from mavlink_bridge.wire.framing import Framer, decode_plain, encode_v2
from tests.bridge_support import wait_until

D = ids.dialect
STATE = VehicleState(time_s=12.34, north_m=1.5, east_m=-2.25, down_m=-100.0, vn_mps=20.0,
                     ve_mps=1.0, vd_mps=-0.5, roll_rad=0.1, pitch_rad=0.05, yaw_rad=0.3,
                     p_radps=0.01, q_radps=-0.02, r_radps=0.03, airspeed_mps=20.5,
                     wind_n_mps=1.0, wind_e_mps=-0.5, wind_d_mps=0.0)
WANTED = ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT", "COMMAND_ACK")


def _messages() -> list:
    return [*telemetry_messages(STATE), D.MAVLink_heartbeat_message(1, 12, 81, 0, 4, 3),
            D.MAVLink_statustext_message(4, b"mode OFFBOARD"),
            D.MAVLink_command_ack_message(511, 0), D.MAVLink_sys_status_message(*[7] * 13)]


def _frames(n: int, system: int = 1) -> list[bytes]:
    mav = D.MAVLink(None, system, 1)
    out = []
    for _ in range(n):
        for msg in _messages():
            out.append(bytes(msg.pack(mav)))
    return out


def _same(a: object, b: object) -> bool:
    """Same type, fields, header, buffer (the link's arrival stamps aside)."""
    da, db = ({k: v for k, v in vars(m).items() if k not in ("_timestamp", "rx_perf_s")}
              for m in (a, b))
    return (type(a) is type(b) and vars(da.pop("_header")) == vars(db.pop("_header"))
            and da == db)


def test_framer_decodes_wanted_ids_as_pymavlink_and_passes_the_rest_raw():
    frames = _frames(40)
    wanted = frozenset(ids.message_id(n) for n in WANTED)
    framer = Framer(D.MAVLink(None), wanted)
    data, got, i = b"".join(frames), [], 0
    rng = random.Random(7)
    while i < len(data):  # cut anywhere, as a serial port or a TCP stream reads
        j = i + rng.randint(1, 120)
        got += list(framer.feed(data[i:j]))
        i = j
    assert [frame for _, frame, _ in got] == frames
    reference = D.MAVLink(None)
    for msg_id, frame, msg in got:
        if msg_id in wanted:
            assert msg is not None and _same(msg, reference.decode(bytearray(frame)))
        else:
            assert msg is None


@pytest.mark.parametrize("name", ["ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD", "WIND_COV",
                                  "HEARTBEAT", "COMMAND_ACK"])
def test_plain_decode_is_pymavlink_decode(name):
    frame = next(f for f in _frames(1) if f[7] == ids.message_id(name))
    assert _same(decode_plain(frame, ids.message_id(name)), D.MAVLink(None).decode(
        bytearray(frame)))


_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
           "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1),
           "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
           "uint64_t": (0, 2**64 - 1)}


def _random_fields(cls: type, rng: random.Random) -> list:
    """Constructor arguments for cls: each in its type's range, often 0 (so that trailing
    zeros are trimmed in many frames), float32-exact or any double."""
    out = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        def one(kind=kind):
            if rng.random() < 0.4:
                return 0
            if kind in ("float", "double"):
                return rng.choice([rng.uniform(-1e6, 1e6), 0.1, -0.0, 1e-30])
            return rng.randint(*_RANGES[kind])
        out.append([one() for _ in range(n)] if n else one())
    return out


def test_encode_v2_is_pymavlink_pack_byte_for_byte_for_every_message_it_covers():
    """Every message of the dialect without text fields, random fields, 20 each."""
    rng = random.Random(3)
    covered = 0
    for cls in D.mavlink_map.values():
        if any("char" in t for t in cls.fieldtypes):
            text = [b"" if "char" in t else 0 for t in cls.fieldtypes]
            if not any(cls.array_lengths[cls.ordered_fieldnames.index(n)]
                       for n, t in zip(cls.fieldnames, cls.fieldtypes) if "char" not in t):
                assert encode_v2(cls(*text), 0, 1, 1) is None
            continue
        covered += 1
        for k in range(20):
            msg = cls(*_random_fields(cls, rng))
            mav = D.MAVLink(None, srcSystem=7, srcComponent=191)
            mav.seq = k * 13 % 256
            assert encode_v2(msg, mav.seq, 7, 191) == bytes(msg.pack(mav)), cls.msgname
    assert covered > 150


def test_framer_counts_bad_checksums_and_noise_and_resynchronises():
    frames = _frames(2)
    bad = bytearray(frames[1])
    bad[12] ^= 0xFF  # a payload byte: the checksum no longer matches
    data = b"\x00\x11" + frames[0] + bytes(bad) + b"\x55" + b"".join(frames[2:])
    framer = Framer(D.MAVLink(None), frozenset({ids.message_id("ATTITUDE")}))
    got = list(framer.feed(data))
    reasons = [frame for kind, frame, _ in got if kind == "bad"]
    assert len(reasons) == 3 and sum("CRC" in r for r in reasons) == 1
    assert [f for kind, f, _ in got if kind != "bad"] == [frames[0], *frames[2:]]


def test_link_decode_only_counts_what_it_does_not_decode(pool):
    vehicle, port = pool.listener(heartbeat=None)
    sender = pool.open(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                       heartbeat=None)
    vehicle.decode_only(["ATTITUDE", "LOCAL_POSITION_NED"])
    vehicle.keep_frames(1000)
    msgs = _messages()
    for msg in msgs:
        sender.send(msg)
    assert wait_until(lambda: vehicle.counters().received == len(msgs))
    got = vehicle.drain()
    # HEARTBEAT is always decoded (the peer table needs it)
    assert [m.get_type() for m in got] == ["ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT"]
    counters = vehicle.counters()
    assert counters.undecoded == len(msgs) - 3 and counters.lost == 0
    frames = vehicle.drain_frames()
    assert len(frames) == len(msgs)
    reference = D.MAVLink(None)
    for msg in got:
        assert _same(msg, reference.decode(bytearray(bytes(msg.get_msgbuf()))))
    assert vehicle.peer(1, 1) is not None and vehicle.peer(1, 1).received == len(msgs)
    vehicle.decode_only(None)  # back to decoding everything
    sender.send(msgs[1])
    assert wait_until(lambda: any(m.get_type() == "GLOBAL_POSITION_INT"
                                  for m in vehicle.drain()))


def test_subscriptions_and_responders_are_always_decoded(pool):
    vehicle, port = pool.listener(heartbeat=None)
    sender = pool.open(f"udpout:127.0.0.1:{port}", heartbeat=None)
    vehicle.decode_only(["ATTITUDE"])
    with vehicle.subscribe("COMMAND_ACK") as acks:
        sender.send(D.MAVLink_command_ack_message(511, 0))
        assert wait_until(lambda: vehicle.counters().received == 1)
        assert acks.get(1.0) is not None


def test_send_payload_sends_the_frames_send_sends_and_leaves_signing_to_send(pool, tmp_path):
    """Link.send_payload (the companion's setpoint of every step) against Link.send of
    the same message, alternating on one link: the same bytes on the wire and in the
    .tlog, one sequence; a signed link sends nothing that way (False)."""
    from mavlink_bridge.core.vocabulary import AttitudeCommand
    from mavlink_bridge.dialects import setpoints
    from mavlink_bridge.wire.link import SigningSpec, Target

    vehicle, port = pool.listener(heartbeat=None)
    vehicle.keep_frames(1000)
    sender = pool.open(f"udpout:127.0.0.1:{port}", source_system=7, source_component=191,
                       heartbeat=None, tlog_path=tmp_path / "sent.tlog")
    rng, target = random.Random(5), Target(1, 1)
    commands = [AttitudeCommand(rng.uniform(-1, 1), rng.uniform(-0.5, 0.5),
                                rng.uniform(-3, 3), rng.random()) for _ in range(40)]
    for k, cmd in enumerate(commands):
        if k % 2:
            sender.send(setpoints.encode_attitude(cmd, target, time_boot_ms=k))
        else:
            payload = setpoints.attitude_payload(cmd, target, time_boot_ms=k)
            assert sender.send_payload(setpoints.ATTITUDE_TARGET_ID, payload) is True
    assert wait_until(lambda: vehicle.counters().received == len(commands))
    mav = D.MAVLink(None, srcSystem=7, srcComponent=191)
    want = []
    for k, cmd in enumerate(commands):
        mav.seq = k
        want.append(bytes(setpoints.encode_attitude(cmd, target, time_boot_ms=k).pack(mav)))
    assert vehicle.drain_frames() == want
    assert sender.counters().sent == len(commands) and vehicle.counters().lost == 0
    sender.close()
    logged = (tmp_path / "sent.tlog").read_bytes()
    assert b"".join(logged[i + 8:i + 8 + len(f)] for i, f in zip(
        itertools.accumulate([0] + [8 + len(f) for f in want[:-1]]), want)) == b"".join(want)
    signed = pool.open(f"udpout:127.0.0.1:{port}", source_system=8, heartbeat=None,
                       signing=SigningSpec.from_passphrase("fwuav test key"))
    payload = setpoints.attitude_payload(commands[0], target)
    assert signed.send_payload(setpoints.ATTITUDE_TARGET_ID, payload) is False
    assert signed.counters().sent == 0
