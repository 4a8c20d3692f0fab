"""MAVSDK (the native v4 binding) takes fw-sim for a PX4 vehicle: it connects, reads
mode, armed state, position and attitude, switches modes and flies offboard with its
own velocity setpoints. fw-sim runs as a subprocess at real time (MAVSDK's timers are
wall-clock), over UDP on 127.0.0.1."""

from __future__ import annotations

import math
import subprocess
import time

import pytest

from tests.bridge_support import free_port, wait_until
from tests.zenoh_support import cli

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry  # noqa: E402

pytestmark = pytest.mark.flaky(reruns=2)  # real time on a shared machine


@pytest.fixture(scope="module")
def vehicle():
    """fw-sim sending to a free UDP port; MAVSDK (as a ground station) listening there."""
    port = free_port()
    sim = subprocess.Popen([*cli("fw-sim"), "--out", f"udpout:127.0.0.1:{port}", "--tcp",
                            f"127.0.0.1:{free_port()}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
        mavsdk.ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == \
            mavsdk.ConnectionResult.SUCCESS
        system = sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield system
    finally:
        sdk.destroy()
        sim.terminate()
        sim.communicate(timeout=10)


def _mode_becomes(telemetry: Telemetry, mode: FlightMode, timeout_s: float = 3.0) -> bool:
    return wait_until(lambda: telemetry.flight_mode() == mode, timeout_s, poll_s=0.05)


def test_mavsdk_sees_mode_armed_position_and_attitude(vehicle):
    tel = Telemetry(vehicle)
    assert _mode_becomes(tel, FlightMode.HOLD)  # AUTO_LOITER after the hand launch
    assert wait_until(tel.armed, 3.0, poll_s=0.05)  # from the 1 Hz HEARTBEAT
    pos = tel.position()
    assert pos.relative_altitude_m == pytest.approx(120.0, abs=3.0)
    assert pos.latitude_deg == pytest.approx(47.397742, abs=0.02)  # within ~2 km of home
    assert pos.longitude_deg == pytest.approx(8.545594, abs=0.03)
    att = tel.attitude_euler()
    assert all(math.isfinite(v) for v in (att.roll_deg, att.pitch_deg, att.yaw_deg))
    assert abs(att.roll_deg) < 45.0 and abs(att.pitch_deg) < 20.0
    ned = tel.position_velocity_ned().velocity
    assert math.hypot(ned.north_m_s, ned.east_m_s) == pytest.approx(25.0, abs=4.0)


def test_mavsdk_switches_modes(vehicle):
    tel, action = Telemetry(vehicle), Action(vehicle)
    action.return_to_launch()
    assert _mode_becomes(tel, FlightMode.RETURN_TO_LAUNCH)
    action.hold()
    assert _mode_becomes(tel, FlightMode.HOLD)


def test_mavsdk_flies_offboard_with_velocity_setpoints(vehicle):
    """Offboard.set_velocity_ned (type_mask 2503): north 25, east 5, climbing 1 m/s."""
    tel, offboard = Telemetry(vehicle), Offboard(vehicle)
    setpoint = VelocityNedYaw(25.0, 5.0, -1.0, 0.0)
    for _ in range(15):  # PX4's rule: a stream of > 1 s at >= 2 Hz before OFFBOARD
        offboard.set_velocity_ned(setpoint)
        time.sleep(0.1)
    offboard.start()
    assert _mode_becomes(tel, FlightMode.OFFBOARD)
    alt0 = tel.position().relative_altitude_m
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        offboard.set_velocity_ned(setpoint)
        time.sleep(0.1)
    v = tel.position_velocity_ned().velocity
    climbed = tel.position().relative_altitude_m - alt0
    assert tel.flight_mode() == FlightMode.OFFBOARD
    assert math.degrees(math.atan2(v.east_m_s, v.north_m_s)) == pytest.approx(
        math.degrees(math.atan2(5.0, 25.0)), abs=4.0)  # the commanded course
    assert math.hypot(v.north_m_s, v.east_m_s) == pytest.approx(25.5, abs=1.5)
    assert -v.down_m_s == pytest.approx(1.0, abs=0.4)
    assert 7.0 < climbed < 11.5  # ~1 m/s over the 10 s, from where OFFBOARD began
    offboard.stop()  # MAVSDK hands back with HOLD
    assert _mode_becomes(tel, FlightMode.HOLD)
