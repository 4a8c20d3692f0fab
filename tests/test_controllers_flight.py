"""Closed-loop flights: every controller on the kinematic stand-in and on SimVehicle.

Errors: cross-track = distance to the path (what the paper's RMSE measures, the start
being on the path); position = distance to the timed reference point. The vehicle
starts at Table II (25 m/s) while the circle's reference flies at 28.3 m/s, so the
position error includes the along-track catch-up. The gains are pinned in
tests/controller_gains.toml; bounds are ~1.5-2x what they achieve (numbers in the
comments), so a regression fails them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import pytest

from companion.config import config_path
from companion.controllers.base import make_controller
from companion.controllers.gains import Gains
from companion.controllers.identification import identify_time_constants
from companion.trajectories import circle, waypoints
from tests.flight import fly, reference_gains
from tests.standin_plant import StandinPlant

NAMES = ("pid", "mfac", "mfpc-pd", "mfpc-l1", "mpc")


def _sim(wind=None):
    from sim_vehicle.vehicle import SimVehicle
    return SimVehicle(wind=wind, seed=0, dt=0.01)


@functools.cache
def _standin_gains() -> Gains:
    """The reference gains with the MPC's model identified on the stand-in, as a user
    of a model-based controller would do for a new airframe (identify_time_constants)."""
    g = reference_gains()
    plant = StandinPlant()
    tau_v, tau_chi = identify_time_constants(plant.reset, plant.step)
    return dataclasses.replace(g, mpc=dataclasses.replace(g.mpc, tau_airspeed_s=tau_v,
                                                          tau_course_s=tau_chi))


def _controller(name: str, plant: str):
    return make_controller(name, _standin_gains() if plant == "standin" else reference_gains())


def _line():
    # due north from the start, at the start's speed: pure regulation
    return waypoints([[0.0, 0.0], [20000.0, 0.0]], speed=25.0)


# cross-track RMSE bounds (m), ~1.5-2x what the reference gains give (in brackets):
# straight line, 40 s from a 10 m offset, errors after 20 s
LINE_XT = {"pid": 1.2, "mfac": 1.5, "mfpc-pd": 0.3, "mfpc-l1": 0.15, "mpc": 0.1}
# [pid 0.70/0.69, mfac 0.06/0.82, mfpc-pd 0.00/0.07, mfpc-l1 0.05/0.06, mpc 0.00/0.00]
# circle, 100 s (one lap) from Table II
CIRCLE_XT_STANDIN = {"pid": 1.2, "mfac": 1.5, "mfpc-pd": 0.5, "mfpc-l1": 0.25, "mpc": 0.06}
# [pid 0.72, mfac 0.86, mfpc-pd 0.32, mfpc-l1 0.14, mpc 0.03]
CIRCLE_XT_SIM = {"pid": 0.16, "mfac": 2.0, "mfpc-pd": 0.13, "mfpc-l1": 0.07, "mpc": 0.08}
# [pid 0.10, mfac 1.19, mfpc-pd 0.08, mfpc-l1 0.04, mpc 0.045]


class _Offset:
    """A plant started 10 m east of the line (to the right of a northbound track)."""

    def __init__(self, plant) -> None:
        self.plant, self.dt = plant, plant.dt

    def reset(self):
        if isinstance(self.plant, StandinPlant):
            return self.plant.reset(east_m=10.0)
        from sim_vehicle.vehicle import InitialCondition
        return self.plant.reset(InitialCondition(east_m=10.0))

    def step(self, cmd):
        return self.plant.step(cmd)


@pytest.mark.parametrize("plant", ["standin", "sim"])
@pytest.mark.parametrize("name", NAMES)
def test_straight_line(name: str, plant: str) -> None:
    p = _Offset(StandinPlant() if plant == "standin" else _sim())
    r = fly(_controller(name, plant), p, _line(), 40.0, skip_s=20.0)
    assert r.cross_track_rmse_m < LINE_XT[name], r


@pytest.mark.parametrize("name", NAMES)
def test_circle_standin(name: str) -> None:
    r = fly(_controller(name, "standin"), StandinPlant(), circle(), 100.0)
    assert r.cross_track_rmse_m < CIRCLE_XT_STANDIN[name], r


@pytest.mark.parametrize("name", NAMES)
def test_circle_sim(name: str) -> None:
    r = fly(_controller(name, "sim"), _sim(), circle(), 100.0)
    assert r.cross_track_rmse_m < CIRCLE_XT_SIM[name], r


@pytest.mark.slow
def test_mfpc_l1_paper_scenarios_on_sim() -> None:
    """The paper's 160 s circle (target RMSE <= 0.10 m) and crosswind (<= 0.65 m)."""
    ctl = _controller("mfpc-l1", "sim")
    r = fly(ctl, _sim(), circle(), 160.0, record_phi=True)
    assert r.cross_track_rmse_m < 0.10, r
    assert r.position_rmse_m < 1.5, r  # includes catching up from 25 to 28.3 m/s
    # Phi stays bounded (and within the reset rule's box) over the whole flight
    g = ctl.data.ppd.g
    phi0 = ctl.data.ppd.phi0
    for phi in r.phi_history:
        assert all(math.isfinite(x) for x in phi)
        assert g.diag_min_ratio * phi0[0] <= phi[0] <= g.diag_max_ratio * phi0[0]
        assert g.diag_min_ratio * phi0[3] <= phi[3] <= g.diag_max_ratio * phi0[3]
        assert abs(phi[1]) <= g.offdiag_max_ratio * phi0[3] + 1e-12
        assert abs(phi[2]) <= g.offdiag_max_ratio * phi0[0] + 1e-12
    assert ctl.opt.qp.failures == 0
    wind = fly(_controller("mfpc-l1", "sim"), _sim("crosswind"), circle(), 160.0)
    assert wind.cross_track_rmse_m < 0.65, wind


def test_phi_bounded_in_long_flight_on_standin() -> None:
    """MFAC's estimate on the stand-in over 160 s: finite and inside the reset box."""
    ctl = _controller("mfac", "standin")
    r = fly(ctl, StandinPlant(), circle(), 160.0, record_phi=True)
    est = ctl.data.ppd
    big = max(max(abs(x) for x in phi) for phi in r.phi_history)
    assert big <= est.g.diag_max_ratio * max(est.phi0) + 1e-12
    assert all(math.isfinite(x) for phi in r.phi_history for x in phi)


def test_mfpc_l1_step_time() -> None:
    """Per-step compute of MFPC-L1 (target: median <= 100 us, p99 <= 300 us on an idle
    core; the bound here is loose because test machines are shared)."""
    plant, traj = _sim(), circle()
    ctl = _controller("mfpc-l1", "sim")
    s = plant.reset()
    ctl.reset(s, traj.reference(0.0))
    times = []
    for _ in range(3000):
        ref = traj.reference(s.time_s)
        t0 = time.thread_time_ns()  # CPU time of this thread: other load does not count
        cmd = ctl.step(s, ref)
        times.append(time.thread_time_ns() - t0)
        s = plant.step(cmd)
    times.sort()
    median_us, p99_us = times[len(times) // 2] / 1e3, times[int(0.99 * len(times))] / 1e3
    assert median_us < 300.0 and p99_us < 1500.0, (median_us, p99_us)


def _along_weighted(predict_from_airspeed: bool) -> Gains:
    """The reference gains with an along-track weight 50x theirs and light smoothing:
    what a tuning that wants the start's speed deficit gone quickly would pick."""
    g = reference_gains()
    return dataclasses.replace(g, mfpc=dataclasses.replace(
        g.mfpc, q_along=10.0, s_airspeed=10.0, predict_from_airspeed=predict_from_airspeed))


def test_mfpc_airspeed_pairing_keeps_a_heavy_along_weight_stable() -> None:
    """Counting the predicted airspeed input from the measured airspeed (the inner loop
    lags the command) is what lets a large along-track weight settle; counted from the
    last command the same weights keep the speed oscillating (docs in mfpc.py)."""
    settled = {}
    for paired in (True, False):
        ctl = make_controller("mfpc-l1", _along_weighted(paired))
        settled[paired] = fly(ctl, _sim(), circle(), 60.0, skip_s=30.0).position_rmse_m
    # [paired 0.0045 m, from the command 0.25 m]
    assert settled[True] < 0.02, settled
    assert settled[False] > 5.0 * settled[True], settled


def test_airspeed_lead_bound_shortens_the_crosswind_catch_ups() -> None:
    """Eq 27's crosswind with the rate bound on the airspeed command itself: without the
    lead bound a catch-up leaves the command far from the measured airspeed (the inner
    loop saturated) and the rate limit takes seconds to bring it back; with it the same
    law recovers sooner. With the rate bound on the ground speed asked for (the
    project's), the catch-ups do not happen and the lead bound changes nothing. A PID
    with a firm along-track loop (kp 1.5, kd 0.7, about what the search gave it):
    [position RMSE after 20 s: command frame, lead 1 m/s 4.33 m, off 7.32 m; ground
    frame 1.80 m either way]"""
    from sim_vehicle.wind import parse_wind

    rmse = {}
    for ground in (False, True):
        for lead in (1.0, 0.0):
            g = reference_gains()
            g = dataclasses.replace(
                g, limits=dataclasses.replace(g.limits, airspeed_lead_max_mps=lead,
                                              airspeed_rate_ground_frame=ground),
                pid=dataclasses.replace(g.pid, along_kp=1.5, along_kd=0.7))
            r = fly(make_controller("pid", g), _sim(parse_wind("crosswind")), circle(),
                    160.0, skip_s=20.0)
            rmse[ground, lead] = r.position_rmse_m
    assert rmse[False, 1.0] < 0.75 * rmse[False, 0.0], rmse
    assert rmse[True, 0.0] < 0.5 * rmse[False, 1.0], rmse
    assert rmse[True, 1.0] == pytest.approx(rmse[True, 0.0], rel=0.01), rmse


def _box_from_table_ii():
    from companion.trajectories import load_trajectory
    from sim_vehicle.vehicle import TABLE_II

    box_file = config_path("trajectories/box.toml")
    return load_trajectory(str(box_file)).anchored(TABLE_II.north_m, TABLE_II.east_m,
                                                   TABLE_II.yaw_rad, 0.0)


def _loop_flight(name: str, gains: Gains, path, duration_s: float):
    from companion.flight_loop import FlightLoop, fly_in_process

    return fly_in_process(_sim(), FlightLoop(make_controller(name, gains), path), duration_s)


def test_mpc_path_preview_sees_corners_and_keeps_the_circle() -> None:
    """mpc.path_preview: the stage targets are the path at the stages' times (the flight
    loop asks the trajectory for them). On the circle they are the circle's closed form
    (the flight agrees to rounding); on the example box the MPC turns before each corner
    (pinned gains, 150 s, after 20 s: 1.12 -> 0.26 m)."""
    from companion.trajectories import load_trajectory

    g = reference_gains()
    ahead = dataclasses.replace(g, mpc=dataclasses.replace(g.mpc, path_preview=True))
    ctl = make_controller("mpc", ahead)
    assert ctl.preview_s == pytest.approx([g.mpc.prediction_step_s * i for i in range(1, 6)])
    circle_path = load_trajectory("circle")
    a, b = (_loop_flight("mpc", x, circle_path, 30.0) for x in (g, ahead))
    assert b.rmse_m == pytest.approx(a.rmse_m, rel=1e-6)
    plain, early = (_loop_flight("mpc", x, _box_from_table_ii(), 150.0) for x in (g, ahead))
    assert not plain.diverged and not early.diverged
    assert early.rmse_settled_m < 0.4 * plain.rmse_settled_m, (plain, early)


def test_mfpc_l1_turn_preview_turns_early_at_corners_and_not_on_a_circle() -> None:
    """mfpc_l1.turn_preview_s takes eq 23's V kappa from the path ahead (through the
    flight loop, which asks the trajectory for it). On the circle the curvature ahead is
    the circle's: the flight is the same to the last digit. On the example box, whose
    corners switch the curvature, the law starts each turn early (pinned gains, 150 s,
    after 20 s: 1.16 -> 0.44 m with the inner loop's 0.8 s course lag)."""
    from companion.trajectories import load_trajectory

    g = reference_gains()
    ahead = dataclasses.replace(g, mfpc_l1=dataclasses.replace(g.mfpc_l1, turn_preview_s=0.8))
    circle_path = load_trajectory("circle")
    assert (_loop_flight("mfpc-l1", ahead, circle_path, 30.0).rmse_m
            == _loop_flight("mfpc-l1", g, circle_path, 30.0).rmse_m)
    plain, early = (_loop_flight("mfpc-l1", x, _box_from_table_ii(), 150.0) for x in (g, ahead))
    assert not plain.diverged and not early.diverged
    assert early.rmse_settled_m < 0.6 * plain.rmse_settled_m, (plain, early)
