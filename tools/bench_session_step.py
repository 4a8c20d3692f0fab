"""fw-companion's per-sample path in one process: the CPU of one flown sample.

    python -m tools.bench_session_step [--steps 2000] [--rounds 3] [--only session|floor]

A real Link (udpin on 127.0.0.1, decode_only, pinned sources, in foreground) and a real
SessionState with MFPC-L1 on the circle and the PX4 attitude writer; a plain UDP socket
plays the vehicle: one datagram per sample (ATTITUDE, VFR_HUD, LOCAL_POSITION_NED, as
fw-sim packs them), sent just before the sample is read. Each sample is read, decoded,
flown, sent and scored by the session's own functions (receive.samples, fly.why_stop,
fly.step), and its main-thread CPU time (time.thread_time_ns) is taken from the
datagram's send to the step's return. The gap before each sample alternates between
none (hot) and a 10 ms sleep (as at 100 Hz in flight), so that the host's drift hits
both alike. The vehicle does not follow the setpoints (the states are a fixed circle):
the work per sample is what matters here, and it is the same on every run.

`floor` flies the same datagrams through the peers bench's bound instead
(fwuav_tools.peers.floor_mfpc_l1: one blocking recv, the frames cut and decoded, MFPC-L1,
the attitude loop, one setpoint packed and sent; no session, no link): the same law on
the same samples, so the difference between the two is the session's and the link's.

Prints the median and mean (us) per gap and round, and the host's load average.
Nothing here is stored: it is for comparing two versions of the code on one host,
run one after the other (`fw-bench --only peers` gives the figures across processes).
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import statistics
import time

from companion.controllers.base import make_controller
from companion.flight_loop import FlightLoop
from companion.session.config import SessionConfig
from companion.session.dialect import make_writer
from companion.session.fly import step, why_stop
from companion.session.receive import READ_MESSAGES, TICK_MESSAGE, samples, take
from companion.session.state import SessionState
from companion.session.support import Tally
from companion.trajectories import load_trajectory
from mavlink_bridge.core import ids
from mavlink_bridge.dialects.autopilots import profile_for
from mavlink_bridge.wire.link import Link

GAPS_S = (0.0, 0.01)
SPEED_MPS, RADIUS_M, PERIOD_S = 12.0, 60.0, 0.01
_D = ids.dialect


def _datagrams(n: int) -> list[bytes]:
    """A vehicle's HEARTBEAT, then n samples of a circle, one datagram each."""
    mav = _D.MAVLink(None, 1, 1)
    out = [bytes(_D.MAVLink_heartbeat_message(
        ids.MAV_TYPE_FIXED_WING, ids.MAV_AUTOPILOT_PX4, 0x81, 0, 4, 3).pack(mav))]
    for k in range(n):
        t = 1.0 + PERIOD_S * k
        chi = SPEED_MPS * t / RADIUS_M
        ms = round(t * 1000)
        msgs = [_D.MAVLink_attitude_message(ms, 0.2, 0.05, chi, 0.0, 0.0, SPEED_MPS / RADIUS_M),
                _D.MAVLink_vfr_hud_message(SPEED_MPS, SPEED_MPS, round(math.degrees(chi)) % 360,
                                           40, 120.0, 0.0),
                _D.MAVLink_local_position_ned_message(
                    ms, RADIUS_M * math.sin(chi), RADIUS_M * (1 - math.cos(chi)), -120.0,
                    SPEED_MPS * math.cos(chi), SPEED_MPS * math.sin(chi), 0.0)]
        out.append(b"".join(bytes(m.pack(mav)) for m in msgs))
    return out


def one_round(steps: int) -> dict[float, list[float]]:
    """Thread CPU us of each flown sample, by the gap before it."""
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    link = Link.open("udpin:127.0.0.1:0", source_system=1, source_component=191,
                     heartbeat=None)
    try:
        address = link.local_address()
        assert address is not None
        link.decode_only(sorted(READ_MESSAGES))
        s = SessionState(link, make_controller("mfpc-l1"), None, SessionConfig())  # type: ignore[arg-type]
        s.tick = link.subscribe(TICK_MESSAGE, maxlen=256)
        link.pin_sources()
        s.profile = profile_for(ids.MAV_AUTOPILOT_PX4)
        s.writer = make_writer(s, "attitude")
        grams = _datagrams(steps + 1)  # the anchor, then `steps` samples
        vehicle.sendto(grams[0] + grams[1], address)
        anchor = None
        deadline = time.monotonic() + 5.0
        while anchor is None and time.monotonic() < deadline:
            for msg in link.drain():
                state = take(s, msg)
                if state is not None:
                    anchor, s.t_rx = state, msg.rx_perf_s
            time.sleep(0.01)
        assert anchor is not None, "the link received nothing"
        path = load_trajectory("circle").anchored(anchor.north_m, anchor.east_m,
                                                  anchor.course_rad, anchor.time_s)
        loop = s.loop = FlightLoop(s.controller, path)
        tally = Tally(anchor.time_s, PERIOD_S)
        s.tick.paused = True
        cpu: dict[float, list[float]] = {gap: [] for gap in GAPS_S}
        with link.foreground():
            flown = samples(s, anchor, tally)
            state, t_rx = next(flown)
            step(s, loop, state, t_rx, tally)
            for k, gram in enumerate(grams[2:]):
                gap = GAPS_S[k % len(GAPS_S)]
                if gap:
                    time.sleep(gap)
                try:
                    while vehicle.recv(65536):  # the setpoints of the samples before
                        pass
                except BlockingIOError:
                    pass
                c0 = time.thread_time_ns()
                vehicle.sendto(gram, address)
                state, t_rx = next(flown)
                why_stop(s, loop, state)
                step(s, loop, state, t_rx, tally)
                if k >= 20:  # the first ones warm up
                    cpu[gap].append((time.thread_time_ns() - c0) * 1e-3)
        return cpu
    finally:
        link.close()
        vehicle.close()


def floor_round(steps: int) -> dict[float, list[float]]:
    """As one_round, through floor_mfpc_l1's step instead of the session."""
    from fwuav_tools.peers.floor_mfpc_l1 import flying_step
    from mavlink_bridge.wire.framing import Framer

    wanted = frozenset(ids.message_id(n) for n in ("HEARTBEAT", "ATTITUDE",
                                                    "LOCAL_POSITION_NED", "VFR_HUD"))
    framer, fly = Framer(_D.MAVLink(None), wanted), flying_step(1.0 / PERIOD_S)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.setblocking(False)
        client.bind(("127.0.0.1", 0))
        address, back = client.getsockname(), vehicle.getsockname()
        cpu: dict[float, list[float]] = {gap: [] for gap in GAPS_S}
        grams = _datagrams(steps + 1)

        def answer(gram: bytes) -> None:
            vehicle.sendto(gram, address)
            for _msg_id, _frame, msg in framer.feed(client.recv(65536)):
                frame = fly(msg) if msg is not None else None
                if frame is not None:
                    client.sendto(frame, back)

        answer(grams[0] + grams[1])  # the anchor
        for k, gram in enumerate(grams[2:]):
            gap = GAPS_S[k % len(GAPS_S)]
            if gap:
                time.sleep(gap)
            try:
                while vehicle.recv(65536):
                    pass
            except BlockingIOError:
                pass
            c0 = time.thread_time_ns()
            answer(gram)
            if k >= 20:
                cpu[gap].append((time.thread_time_ns() - c0) * 1e-3)
        return cpu
    finally:
        vehicle.close()
        client.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--only", choices=("session", "floor"))
    args = parser.parse_args(argv)
    print(f"load average at start {os.getloadavg()[0]:.2f}")
    kinds = {"session": one_round, "floor": floor_round}
    for rnd in range(args.rounds):
        for name, fly in kinds.items():
            if args.only not in (None, name):
                continue
            cpu = fly(args.steps)
            cells = "  ".join(f"gap {gap * 1e3:g} ms: median {statistics.median(v):6.1f} us, "
                              f"mean {statistics.fmean(v):6.1f} us" for gap, v in cpu.items())
            print(f"round {rnd + 1} {name:7s}: {cells}")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
