"""50 Hz telemetry from a relay to fw-monitor in another process, counted by sequence
number: peer to peer, and client to client through fw-router."""

from __future__ import annotations

import json

import pytest

from mavlink_bridge.relay import Relay
from mavlink_bridge.zenoh_config import ZenohSettings
from tests.zenoh_support import SteadyPublisher, cli, endpoint, free_port, router, running
from tests.zenoh_support import wait_router as wait_ready

WATCH_S = 3.0


def _watch(relay: Relay, *monitor_args: str) -> dict:
    """Run fw-monitor --json for WATCH_S while the relay publishes at 50 Hz; its last line."""
    with SteadyPublisher(relay, 50.0) as pub, running(
        *cli("fw-monitor"), "--json", "--duration", str(WATCH_S), *monitor_args
    ) as mon:
        rc = mon.finish(WATCH_S + 10.0)
        sent = pub.sent
    assert rc == 0, mon.lines("err")
    lines = [json.loads(line) for line in mon.lines()]
    mine = [rec for rec in lines if rec["sysid"] == relay.sysid]
    assert mine, f"monitor saw no vehicle: {mon.lines('err')}"
    last = mine[-1]
    assert sent >= 50 * WATCH_S
    return last


def _assert_complete(last: dict) -> None:
    got, lost = last["state_received"], last["state_lost"]
    assert got >= 0.9 * 50 * (WATCH_S - 1.0), f"only {got} state samples"
    assert got / (got + lost) >= 0.99, f"{lost} of {got + lost} state samples lost"
    t_got, t_lost = last["tracking_received"], last["tracking_lost"]
    assert t_got / (t_got + t_lost) >= 0.99
    assert last["rate_hz"] >= 90.0  # state + tracking at 50 Hz each
    assert last["alerts"] == []


def test_50hz_direct_peer_to_peer():
    ep = endpoint()
    with Relay(ZenohSettings(listen=(ep,)), 4) as relay:
        last = _watch(relay, "--zenoh-connect", ep)
        assert relay.dropped == 0
    _assert_complete(last)
    assert last["mode"] == "OFFBOARD" and last["alive"] == ["companion"]


@pytest.mark.timeout(60)
def test_50hz_through_fw_router_in_client_mode():
    port = free_port()
    with router(port) as rtr:
        wait_ready(rtr)
        settings = ZenohSettings(mode="client", connect=(endpoint(port),))
        with Relay(settings, 5) as relay:
            last = _watch(relay, "--zenoh-mode", "client", "--zenoh-connect", endpoint(port))
            assert relay.dropped == 0
    _assert_complete(last)
    assert rtr.popen.returncode == 0  # stopped cleanly by SIGTERM
    assert "fw-router: stopped" in rtr.lines()
