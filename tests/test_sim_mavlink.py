"""fw-sim as a real subprocess, seen by pymavlink's mavutil as MAVProxy and scripts use it.

Every test starts `python -m sim_vehicle.cli` on free 127.0.0.1 ports, talks to it over
real UDP/TCP, measures rates and delays in the vehicle's own time (time_boot_ms), and
stops it with SIGINT/SIGTERM, checking the exit summary.
"""

from __future__ import annotations

import collections
import math
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from mavlink_bridge.core import geo, ids
from mavlink_bridge.core.vocabulary import AttitudeCommand, GuidanceCommand
from mavlink_bridge.dialects import autopilot_messages as am
from mavlink_bridge.dialects import px4, setpoints
from mavlink_bridge.wire.link import Target
from sim_vehicle.endpoint import server_endpoints
from tests.bridge_support import free_port

HOME = (46.5, 7.25, 500.0)
VEHICLE = Target(1, 1)


class FwSim:
    """One fw-sim process; always killed at teardown."""

    def __init__(self, *args: str) -> None:
        self.args = [sys.executable, "-m", "sim_vehicle.cli", *args]
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.stdout = self.stderr = ""

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        self.stdout, self.stderr = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate(timeout=5)


class Client:
    """A mavutil connection that records everything and tracks the vehicle's sim time."""

    def __init__(self, url: str, source_system: int = 255, source_component: int = 190) -> None:
        from pymavlink import mavutil  # after mavlink_bridge.core.ids has chosen MAVLink 2

        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component)
        self.msgs: dict[str, list] = collections.defaultdict(list)
        self.sim_s = -1.0
        self.on_tick: Callable[[], None] | None = None

    def pump(self, wall_s: float, until: Callable[[], bool] | None = None) -> bool:
        """Receive for up to wall_s; True as soon as until() holds (or at the end if None)."""
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.msgs[msg.get_type()].append(msg)
                if msg.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    self.sim_s = max(self.sim_s, msg.time_boot_ms / 1000.0)
                    if self.on_tick is not None:
                        self.on_tick()
            if until is not None and until():
                return True
        return until is None

    def wait_sim(self, seconds: float, wall_limit_s: float = 20.0) -> None:
        """Receive until the vehicle's clock has advanced by `seconds`."""
        if self.sim_s < 0:
            assert self.pump(wall_limit_s, lambda: self.sim_s >= 0), "no telemetry"
        end = self.sim_s + seconds
        assert self.pump(wall_limit_s, lambda: self.sim_s >= end), "vehicle clock stalled"

    def mark(self) -> dict[str, int]:
        """How many of each kind arrived so far (to search only what comes after)."""
        return {k: len(v) for k, v in self.msgs.items()}

    def first(self, kind: str, pred: Callable[[object], bool] = lambda m: True,
              wall_s: float = 3.0, since: dict[str, int] | None = None) -> object:
        """The first `kind` matching pred that arrived after `since` (default: now)."""
        seen = (since if since is not None else self.mark()).get(kind, 0)
        found: list = []

        def hit() -> bool:
            nonlocal seen
            new = self.msgs[kind][seen:]
            seen += len(new)
            found.extend(m for m in new if pred(m))
            return bool(found)

        self.pump(wall_s, hit)
        assert found, f"no {kind} within {wall_s} s"
        return found[0]

    def ack(self, command: int, wall_s: float = 3.0) -> int:
        return self.first("COMMAND_ACK", lambda m: m.command == command, wall_s).result

    def command(self, command: int, *params: float) -> int:
        values = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(1, 1, command, 0, *values)
        return self.ack(command)

    def mode(self) -> str:
        hb = self.msgs["HEARTBEAT"][-1]
        return px4.decode_custom_mode(hb.custom_mode)

    def close(self) -> None:
        self.conn.close()


def sim_rate_hz(msgs: list) -> float:
    """Messages per second of vehicle time over a list of time_boot_ms-stamped messages."""
    span_s = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
    return (len(msgs) - 1) / span_s


def summary_number(text: str, pattern: str) -> int:
    m = re.search(pattern, text)
    assert m is not None, f"{pattern!r} not in {text!r}"
    return int(m.group(1))


@pytest.fixture
def procs():
    started: list[FwSim] = []
    clients: list[Client] = []
    try:
        yield started, clients
    finally:
        for c in clients:
            c.close()
        for p in started:
            p.kill()


def start(procs, *args: str, companion: bool = False) -> tuple[FwSim, Client]:
    """fw-sim sending to one free UDP port (a GCS or a companion there) and no TCP."""
    started, clients = procs
    port = free_port()
    client = Client(f"udpin:127.0.0.1:{port}", *((1, 191) if companion else ()))
    clients.append(client)
    sim = FwSim("--out", f"udpout:127.0.0.1:{port}", "--tcp", "off", *args)
    started.append(sim)
    assert client.pump(8.0, lambda: bool(client.msgs["HEARTBEAT"])), "no HEARTBEAT"
    client.conn.target_system, client.conn.target_component = 1, 1
    return sim, client


def test_ground_station_sees_a_px4_flapping_wing_at_home(procs):
    tcp_port = free_port(socket.SOCK_STREAM)
    home = ",".join(f"{v:g}" for v in HOME)
    sim, gcs = start(procs, "--speedup", "5", "--home", home, "--tcp", f"127.0.0.1:{tcp_port}")
    hb = gcs.msgs["HEARTBEAT"][0]
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (16, 12, 1, 1)
    assert gcs.conn.flightmode == "LOITER" and gcs.conn.motors_armed()
    gcs.wait_sim(4.0)
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED"):
        assert sim_rate_hz(gcs.msgs[kind][5:]) == pytest.approx(50.0, abs=1.0), kind
    for kind in ("GLOBAL_POSITION_INT", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED"):
        assert sim_rate_hz(gcs.msgs[kind][2:]) == pytest.approx(10.0, abs=0.5), kind
    for kind in ("SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_RAW_INT",
                 "SYSTEM_TIME"):
        assert len(gcs.msgs[kind]) >= 3, kind
    gpi = gcs.msgs["GLOBAL_POSITION_INT"][-1]
    lpn = {m.time_boot_ms: m for m in gcs.msgs["LOCAL_POSITION_NED"]}[gpi.time_boot_ms]
    # GLOBAL_POSITION_INT maps to local NED as PX4's does (its map projection)
    north_m, east_m, _ = geo.geodetic_to_ned(gpi.lat / 1e7, gpi.lon / 1e7, HOME[2],
                                             geo.GeoOrigin(*HOME), "px4")
    assert north_m == pytest.approx(lpn.x, abs=0.05)  # degE7 resolution is 1.1 cm
    assert east_m == pytest.approx(lpn.y, abs=0.05)
    flat_north_m = math.radians(gpi.lat / 1e7 - HOME[0]) * 6378137.0
    assert abs(flat_north_m - lpn.x) > 0.05 or abs(lpn.x) < 40.0  # not the flat earth
    assert abs(gpi.lat / 1e7 - HOME[0]) < 0.01 and abs(gpi.lon / 1e7 - HOME[1]) < 0.01
    assert gpi.relative_alt / 1000.0 == pytest.approx(120.0, abs=3.0)
    assert gpi.alt / 1000.0 == pytest.approx(HOME[2] + 120.0, abs=3.0)
    homepos = gcs.msgs["HOME_POSITION"][-1]
    assert (homepos.latitude, homepos.longitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
    assert gcs.msgs["EXTENDED_SYS_STATE"][-1].landed_state == am.MAV_LANDED_STATE_IN_AIR
    assert gcs.msgs["GPS_RAW_INT"][-1].fix_type == 3
    assert gcs.msgs["VFR_HUD"][-1].airspeed == pytest.approx(25.0, abs=2.0)
    tcp = Client(f"tcp:127.0.0.1:{tcp_port}")
    procs[1].append(tcp)
    assert tcp.pump(3.0, lambda: len(tcp.msgs["ATTITUDE"]) >= 10), "nothing on the TCP port"
    assert sim.stop(signal.SIGTERM) == 0, sim.stderr
    assert "sysid 1" in sim.stdout and "speedup 5x" in sim.stdout
    assert f"tcpin:127.0.0.1:{tcp_port}" in sim.stdout


def test_modes_commands_params_and_time(procs):
    sim, gcs = start(procs, "--speedup", "5")
    mark = gcs.mark()
    gcs.conn.set_mode("OFFBOARD")  # no setpoint stream yet
    assert gcs.ack(ids.MAV_CMD_DO_SET_MODE) == ids.MAV_RESULT_TEMPORARILY_REJECTED
    refusal = gcs.first("STATUSTEXT", lambda m: "Offboard" in m.text, since=mark)
    assert "no setpoint stream" in refusal.text
    gcs.conn.set_mode("RTL")  # pymavlink's PX4 path: DO_SET_MODE from px4_map
    assert gcs.ack(ids.MAV_CMD_DO_SET_MODE) == ids.MAV_RESULT_ACCEPTED
    assert gcs.pump(3.0, lambda: gcs.conn.flightmode == "RTL")
    mark = gcs.mark()
    altctl = px4.encode_custom_mode("ALTCTL")  # SET_MODE (11), as older MAVProxy sends it
    gcs.conn.mav.set_mode_send(1, ids.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, altctl)
    refused = gcs.first("STATUSTEXT", lambda m: "ALTCTL refused" in m.text, since=mark)
    assert "no manual control" in refused.text and gcs.conn.flightmode == "RTL"
    mission = px4.encode_custom_mode("AUTO_MISSION")
    gcs.conn.mav.set_mode_send(1, ids.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mission)
    assert gcs.pump(3.0, lambda: gcs.conn.flightmode == "MISSION")
    gcs.conn.set_mode("LOITER")
    assert gcs.pump(3.0, lambda: gcs.conn.flightmode == "LOITER")
    assert gcs.command(ids.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == ids.MAV_RESULT_DENIED  # in air
    assert gcs.conn.motors_armed()
    assert gcs.command(183, 1, 1500) == ids.MAV_RESULT_UNSUPPORTED  # DO_SET_SERVO
    mark = gcs.mark()
    assert gcs.command(ids.MAV_CMD_REQUEST_MESSAGE, 148) == ids.MAV_RESULT_ACCEPTED
    version = gcs.first("AUTOPILOT_VERSION", since=mark)
    assert version.capabilities & am.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.flight_sw_version >> 24 == 1
    assert gcs.command(ids.MAV_CMD_REQUEST_MESSAGE, 99999) == ids.MAV_RESULT_DENIED
    # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 100 Hz of vehicle time (every step)
    assert gcs.command(ids.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 10000) == ids.MAV_RESULT_ACCEPTED
    gcs.wait_sim(0.2)
    n0 = len(gcs.msgs["LOCAL_POSITION_NED"])
    gcs.wait_sim(3.0)
    assert sim_rate_hz(gcs.msgs["LOCAL_POSITION_NED"][n0:]) == pytest.approx(100.0, abs=1.0)
    assert gcs.command(ids.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == ids.MAV_RESULT_ACCEPTED
    gcs.wait_sim(0.1)
    n_att = len(gcs.msgs["ATTITUDE"])
    gcs.wait_sim(1.0)
    assert len(gcs.msgs["ATTITUDE"]) == n_att  # ATTITUDE stopped
    # COMMAND_INT too: DO_CHANGE_SPEED to 22 m/s shows in FW_AIRSPD_TRIM
    gcs.conn.mav.command_int_send(1, 1, 0, am.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 0, 22.0, -1, 0,
                                  0, 0, 0.0)
    assert gcs.ack(am.MAV_CMD_DO_CHANGE_SPEED) == ids.MAV_RESULT_ACCEPTED
    # parameters, as QGroundControl / MAVProxy fetch them
    gcs.conn.mav.param_request_list_send(1, 1)
    assert gcs.pump(3.0, lambda: len(gcs.msgs["PARAM_VALUE"]) >= 22)
    gcs.pump(0.3)
    values = gcs.msgs["PARAM_VALUE"]
    count = values[0].param_count
    assert count == 22 and len(values) == count
    assert sorted(v.param_index for v in values) == list(range(count))
    by_name = {v.param_id: v.param_value for v in values}
    assert by_name["COM_OF_LOSS_T"] == 1.0 and by_name["FW_AIRSPD_TRIM"] == 22.0
    gcs.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, am.MAV_PARAM_TYPE_REAL32)
    echo = gcs.first("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
    assert echo.param_value == 2.5 and echo.param_count == 22
    mark = gcs.mark()
    gcs.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", -4.0, am.MAV_PARAM_TYPE_REAL32)
    assert gcs.first("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 2.5
    refused = gcs.first("STATUSTEXT", lambda m: "refused" in m.text, since=mark)
    assert "outside" in refused.text
    gcs.conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    assert gcs.first("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 2.5
    # TIMESYNC answered with the vehicle's clock
    gcs.conn.mav.timesync_send(0, 123456789)
    ts = gcs.first("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert ts.tc1 / 1e9 == pytest.approx(gcs.sim_s, abs=0.5)
    assert sim.stop() == 0, sim.stderr
    assert summary_number(sim.stdout, r"unsupported (\d+)") == 1


def _bad_setpoints(good: GuidanceCommand) -> list[tuple[str, object]]:
    """One of each kind the vehicle must not fly, each steering elsewhere (course -2):
    five it refuses and one for another system, which it passes over."""
    wrong = GuidanceCommand(good.airspeed_mps, -2.0, good.altitude_m + 30.0)
    nan, fast, mask, frame, other = (setpoints.encode_guidance(wrong, VEHICLE)
                                     for _ in range(5))
    nan.vx = math.nan
    fast.vx, fast.vy = 60.0, -60.0  # 85 m/s
    mask.type_mask = ids.ATTITUDE_TYPE_MASK
    frame.coordinate_frame = ids.dialect.MAV_FRAME_BODY_NED
    other.target_system = 7
    att = setpoints.encode_attitude(AttitudeCommand(0.5, 0.0, 0.0, 0.5), VEHICLE)
    att.thrust = math.inf
    return [("non_finite", nan), ("out_of_range", fast), ("type_mask", mask),
            ("frame", frame), ("target", other), ("non_finite", att)]


def test_offboard_entry_bad_setpoints_and_setpoint_loss(procs):
    """With the emulator's extension, where 3555 steers (a PX4 fixed-wing's does not)."""
    sim, comp = start(procs, "--speedup", "5", "--guidance-extension", companion=True)
    good = GuidanceCommand(24.0, 1.0, 125.0)
    sent = collections.Counter()
    stream = {"cmd": good, "next": 0.0, "on": True, "bad": [], "last_s": 0.0}

    def send_due() -> None:  # the companion's 10 Hz setpoint stream, paced by vehicle time
        if not stream["on"] or comp.sim_s < stream["next"]:
            return
        cmd = stream["cmd"]
        comp.conn.mav.send(setpoints.encode_setpoint(cmd, VEHICLE))
        sent["good"] += 1
        stream["last_s"] = comp.sim_s
        if stream["bad"] and sent["good"] % 3 == 0:
            code, msg = stream["bad"].pop(0)
            comp.conn.mav.send(msg)
            sent[code] += 1
        stream["next"] = comp.sim_s + 0.1

    comp.on_tick = send_due
    comp.wait_sim(1.6)
    comp.conn.set_mode("OFFBOARD")
    assert comp.ack(ids.MAV_CMD_DO_SET_MODE) == ids.MAV_RESULT_ACCEPTED
    assert comp.pump(3.0, lambda: comp.mode() == "OFFBOARD")
    stream["bad"] = _bad_setpoints(good) * 2
    comp.wait_sim(18.0)
    lpn = comp.msgs["LOCAL_POSITION_NED"][-1]
    assert comp.mode() == "OFFBOARD" and not stream["bad"]
    assert abs(math.atan2(lpn.vy, lpn.vx) - 1.0) < math.radians(5.0)  # the good course
    assert -lpn.z == pytest.approx(125.0, abs=3.0)
    target = comp.msgs["POSITION_TARGET_LOCAL_NED"][-1]
    assert math.atan2(target.vy, target.vx) == pytest.approx(1.0, abs=1e-5)
    texts = [m.text for m in comp.msgs["STATUSTEXT"]]
    assert any(t.startswith("setpoint rejected") for t in texts), texts
    # the attitude interface: SET_ATTITUDE_TARGET roll 0.3 rad
    stream["cmd"] = AttitudeCommand(0.3, 0.06, 0.0, 0.55)
    comp.wait_sim(3.0)
    att = comp.msgs["ATTITUDE"][-1]
    assert att.roll == pytest.approx(0.3, abs=0.05)
    # setpoint loss: stop the stream; AUTO_LOITER within 1.5 s of vehicle time
    stream["on"] = False
    lost_at_s = stream["last_s"]
    alt_at_loss = -comp.msgs["LOCAL_POSITION_NED"][-1].z
    assert comp.pump(5.0, lambda: comp.mode() == "AUTO_LOITER")
    switched_s = comp.sim_s
    assert 0.9 < switched_s - lost_at_s <= 1.5
    assert any("lost" in m.text for m in comp.msgs["STATUSTEXT"])
    n0 = len(comp.msgs["LOCAL_POSITION_NED"])
    comp.wait_sim(15.0)
    alts = [-m.z for m in comp.msgs["LOCAL_POSITION_NED"][n0:]]
    assert max(abs(a - alt_at_loss) for a in alts) < 5.0
    assert comp.mode() == "AUTO_LOITER"
    assert sim.stop() == 0, sim.stderr
    n_bad = sum(v for k, v in sent.items() if k != "good")
    assert n_bad == 12 and sent["target"] == 2
    # one for another system is passed over without a word, as PX4 does: not rejected
    assert summary_number(sim.stdout, r"rejected (\d+)") == n_bad - sent["target"]
    assert summary_number(sim.stdout, r"setpoints for other systems (\d+)") == sent["target"]
    assert summary_number(sim.stdout, r"accepted (\d+)") == sent["good"]
    assert summary_number(sim.stdout, r"non_finite (\d+)") == 4
    assert summary_number(sim.stdout, r"offboard losses (\d+)") == 1


def test_px4_one_setpoint_then_offboard_and_velocity_only_said_once(procs):
    sim, comp = start(procs, "--speedup", "5", companion=True)
    comp.wait_sim(0.5)
    lpn = comp.msgs["LOCAL_POSITION_NED"][-1]
    path = GuidanceCommand(25.0, 0.0, 120.0)
    comp.conn.mav.send(setpoints.encode_path(path, lpn.x, lpn.y, VEHICLE))
    comp.conn.set_mode("OFFBOARD")  # right after ONE setpoint, as MAVSDK's start() does
    assert comp.ack(ids.MAV_CMD_DO_SET_MODE) == ids.MAV_RESULT_ACCEPTED
    mark = comp.mark()
    velocity = GuidanceCommand(25.0, math.pi / 2, 120.0)
    stream = {"next": 0.0}

    def send_due() -> None:
        if comp.sim_s >= stream["next"]:
            comp.conn.mav.send(setpoints.encode_guidance(velocity, VEHICLE))
            stream["next"] = comp.sim_s + 0.1

    comp.on_tick = send_due
    comp.wait_sim(4.0)
    assert comp.mode() == "OFFBOARD"
    texts = "".join(m.text for m in comp.msgs["STATUSTEXT"][mark.get("STATUSTEXT", 0):])
    assert texts.count("offboard: type_mask 3555 steers nothing on a PX4 fixed-wing "
                       "(velocity without position)") == 1, texts  # in 50-char chunks
    last = comp.msgs["LOCAL_POSITION_NED"][-1]
    assert abs(math.degrees(math.atan2(last.vy, last.vx))) < 20.0  # not towards 90 deg
    assert sim.stop() == 0, sim.stderr


def test_speedup_10_runs_ten_times_real_time_and_stops_after_duration(procs, tmp_path):
    tlog = tmp_path / "flight.tlog"
    sim, gcs = start(procs, "--speedup", "10", "--duration", "40", "--instance", "3",
                     "--tlog", str(tlog))
    assert gcs.msgs["HEARTBEAT"][0].get_srcSystem() == 4  # sysid 1 + instance 3
    gcs.wait_sim(0.5)
    t0, s0 = time.monotonic(), gcs.sim_s
    gcs.pump(2.0)
    ratio = (gcs.sim_s - s0) / (time.monotonic() - t0)
    assert 8.0 < ratio < 12.0, ratio
    assert sim.proc.wait(timeout=10) == 0
    sim.stop()
    assert "sim 40.00 s" in sim.stdout and "sysid 4" in sim.stdout, sim.stdout
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    times = []
    while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        times.append(m.time_boot_ms)
    log.close()
    assert len(times) == 2000 and times[-1] - times[0] == 39980  # 50 Hz for 40 s of sim time


@pytest.mark.parametrize(("make_args", "needle"), [
    (lambda port, f: ["--tcp", f"127.0.0.1:{port}"], "tcpin:127.0.0.1:{port}"),
    (lambda port, f: ["--out", f"udpin:127.0.0.1:{port}"], "udpin:127.0.0.1:{port}"),
    (lambda port, f: ["--wind", "gale"], "wind 'gale'"),
    (lambda port, f: ["--params", f], "unknown key 'wingspan'"),
    (lambda port, f: ["--params", f + ".missing"], "params file"),
    (lambda port, f: ["--home", "47.4,8.5"], "--home"),
    (lambda port, f: ["--speedup", "0"], "--speedup"),
    (lambda port, f: ["--param", "COM_OF_LOSS_T=-1"], "COM_OF_LOSS_T"),
    (lambda port, f: ["--sysid", "300"], "--sysid"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, make_args, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text("wingspan = 3.0\n")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        tcp.bind(("127.0.0.1", 0))
        tcp.listen(1)
        port = tcp.getsockname()[1]
        udp.bind(("127.0.0.1", port))  # the same number, taken for UDP too
        args = ["--out", f"udpout:127.0.0.1:{free_port()}", "--tcp", "off",
                *make_args(port, str(bad))]
        r = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", *args],
                           capture_output=True, text=True, timeout=30, check=False)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle.format(port=port) in lines[0], r.stderr
    if "127.0.0.1" in needle:
        assert "in use" in lines[0]


def test_ardupilot_personality_over_sockets(procs):
    """mavutil names ArduPlane's modes; three TCP ports; GUIDED_CHANGE_* as COMMAND_INT."""
    from mavlink_bridge.dialects import ardupilot

    tcp_ports = [free_port(socket.SOCK_STREAM) for _ in range(3)]
    tcp_args = [a for p in tcp_ports for a in ("--tcp", f"127.0.0.1:{p}")]
    sim, gcs = start(procs, "--autopilot", "ardupilot", "--speedup", "5", *tcp_args)
    hb = gcs.msgs["HEARTBEAT"][0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (1, 3, 12)
    assert gcs.conn.flightmode == "LOITER" and gcs.conn.motors_armed()
    gcs.conn.set_mode("GUIDED")  # pymavlink's ArduPilot path (DO_SET_MODE, mode number)
    assert gcs.ack(ids.MAV_CMD_DO_SET_MODE) == ids.MAV_RESULT_ACCEPTED
    assert gcs.pump(3.0, lambda: gcs.conn.flightmode == "GUIDED")
    gcs.conn.mav.set_mode_send(1, ids.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)  # SET_MODE
    assert gcs.ack(ids.dialect.MAVLINK_MSG_ID_SET_MODE) == ids.MAV_RESULT_ACCEPTED
    assert gcs.command(ids.MAV_CMD_DO_SET_MODE, 1, 19) == ids.MAV_RESULT_FAILED  # QLOITER
    assert gcs.command(ids.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90.0, 1.0) == \
        ids.MAV_RESULT_UNSUPPORTED  # COMMAND_LONG
    gcs.conn.mav.send(ardupilot.change_course(VEHICLE, math.pi / 2, math.radians(30.0)))
    assert gcs.ack(ids.MAV_CMD_GUIDED_CHANGE_HEADING) == ids.MAV_RESULT_ACCEPTED
    gcs.conn.mav.send(ardupilot.change_speed(VEHICLE, 90.0))
    assert gcs.ack(ids.MAV_CMD_GUIDED_CHANGE_SPEED) == ids.MAV_RESULT_DENIED
    gcs.wait_sim(20.0)
    lpn = gcs.msgs["LOCAL_POSITION_NED"][-1]
    assert math.degrees(math.atan2(lpn.vy, lpn.vx)) == pytest.approx(90.0, abs=3.0)
    gcs.conn.set_mode("RTL")
    assert gcs.pump(3.0, lambda: gcs.conn.flightmode == "RTL")
    gcs.conn.mav.send(ardupilot.change_speed(VEHICLE, 22.0))
    assert gcs.ack(ids.MAV_CMD_GUIDED_CHANGE_SPEED) == ids.MAV_RESULT_FAILED  # not GUIDED
    for port in tcp_ports:
        tcp = Client(f"tcp:127.0.0.1:{port}")
        procs[1].append(tcp)
        assert tcp.pump(3.0, lambda t=tcp: len(t.msgs["ATTITUDE"]) >= 5), port
    assert sim.stop() == 0, sim.stderr
    assert "ArduPlane flapping-wing airborne LOITER armed" in sim.stdout


def test_ardupilot_default_ports_are_sitl_serial_0_1_2():
    assert server_endpoints(1, ["udpout:127.0.0.1:1"], "default", "ardupilot") == [
        "udpout:127.0.0.1:1", "tcpin:0.0.0.0:5770", "tcpin:0.0.0.0:5772",
        "tcpin:0.0.0.0:5773"]
