"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from tests.bridge_support import LinkPool


@pytest.fixture
def pool():
    """Links opened through it are closed after the test, pass or fail."""
    p = LinkPool()
    try:
        yield p
    finally:
        p.close_all()


CPU_MODULES = frozenset({
    "test_ardupilot_firmware", "test_bench", "test_bounds", "test_bridge_bandwidth",
    "test_bridge_ids", "test_bridge_setpoints", "test_campaign", "test_cli_conventions",
    "test_companion_attitude", "test_companion_dialects", "test_companion_report",
    "test_companion_retake", "test_companion_streams", "test_controllers",
    "test_identify_fit", "test_identify_logs",
    "test_controllers_flight", "test_firmware", "test_gains", "test_geo", "test_missions",
    "test_mfpc_defer", "test_mission_plan", "test_packaging", "test_peers",
    "test_physics_ardupilot", "test_physics_bench", "test_physics_codec", "test_physics_px4",
    "test_prediction", "test_properties", "test_published", "test_sim_missions",
    "test_px4_firmware", "test_readme", "test_reproduce", "test_robustness",
    "test_session_phases", "test_sim_autopilot", "test_sim_dynamics",
    "test_sim_mavlink_units", "test_trajectories", "test_tune", "test_extras",
})
"""Modules that fly nothing against the wall clock (in-process flights, parsers, CLIs'
help and files): marked `cpu`. `make test` (tests/run_split.py) runs them in a second
pytest at the lowest priority beside the rest, whose real-time flights keep the cores
they need. A module not listed counts as real-time: the safe side."""


REALTIME_MODULES = frozenset({"test_bridge_timesync", "test_companion_serial",
                              "test_sim_serial", "test_companion_zenoh", "test_fleet",
                              "test_relay_fabric", "test_sim_mavlink"})
"""Modules that measure the wall clock (TIMESYNC round trips and ages, UART pacing, the
share of a real-time stream that reaches each Zenoh subscriber: 97.9 % was measured with
three other modules beside it, against the >= 99 % asserted; test_sim_mavlink's client
paces its setpoint stream against PX4's 1 s offboard-loss timer at speed-up 5, 0.2 s of
wall time, and was starved past it twice on a slow hour beside three modules): marked
`realtime`, as are a few tests in other modules (`@pytest.mark.realtime`: the real-time
latency flight of test_companion_e2e, the TCP-stall flight). `make test`
runs them after the rest, with nothing of its own beside them: a CPU-bound neighbour,
even at nice 19, doubles a flight's median latency on this 2-core machine
(tests/run_split.py)."""


UART_MODULES = frozenset({"test_bridge_timesync", "test_companion_serial", "test_sim_serial"})
"""Real-time modules that pace bytes through pty pairs or measure TIMESYNC ages: one after
the other on one worker of the real-time session (tests/run_split.py REALTIME_WORKERS).
With two such modules side by side a 921600 cable lost a frame and a sample's age came
out below -rtt_min/2; beside one Zenoh or fleet module they keep their margins."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark the `cpu` and `realtime` modules. Tests marked `cluster` run last: a Dask
    cluster leaves threads in this process (its event loop, offload pools) that would
    take CPU from the real-time flights."""
    for item in items:
        if item.path.stem in CPU_MODULES:
            item.add_marker(pytest.mark.cpu)
        elif item.path.stem in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)
        if item.get_closest_marker("realtime") is not None:  # a worker per group
            group = "uart" if item.path.stem in UART_MODULES else item.path.stem
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.get_closest_marker("cluster") is not None)
