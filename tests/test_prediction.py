"""Dead reckoning over the link's delay (companion/prediction.py), against the emulator."""

from __future__ import annotations

import math

import pytest

from companion.prediction import lead_s, predict
from sim_vehicle.px4_firmware import Px4Firmware
from sim_vehicle.vehicle import SimVehicle


def _loiter_states(seconds: float) -> list:
    fw = Px4Firmware(SimVehicle())
    states = []
    while fw.state.time_s < seconds:
        states.append(fw.step())
    return states


@pytest.mark.parametrize("lead", [0.05, 0.1, 0.2])
def test_a_turning_vehicle_is_predicted_to_centimetres(lead: float) -> None:
    """In the emulator's steady 150 m loiter (25 m/s, ~23 deg of bank), the state `lead`
    ahead lies within a few cm of where the vehicle really is, against metres when the
    sample is taken as it is."""
    states = _loiter_states(60.0)
    k = round(lead / 0.01)
    errors, stale = [], []
    for i in range(3000, len(states) - k, 97):
        now, later = states[i], states[i + k]
        p = predict(now, lead)
        assert p.time_s == pytest.approx(later.time_s)
        errors.append(math.hypot(p.north_m - later.north_m, p.east_m - later.east_m))
        stale.append(math.hypot(now.north_m - later.north_m, now.east_m - later.east_m))
    assert max(errors) < 0.02 * (lead / 0.05) ** 2 + 0.02, max(errors)
    assert min(stale) > 0.9 * 25.0 * lead


def test_lead_is_age_plus_half_the_round_trip_in_vehicle_seconds() -> None:
    assert lead_s(0.010, 0.020, 5.0) == pytest.approx(0.1)
    assert lead_s(0.001, 0.001, 1.0) == 0.0  # a clean link's millisecond: not predicted
    assert lead_s(math.nan, 0.01, 1.0) == 0.0 and lead_s(5.0, 0.0, 1.0) == 1.0
    s = _loiter_states(1.0)[-1]
    assert predict(s, 0.0) is s


def test_a_predicted_flight_is_scored_at_the_samples_own_time() -> None:
    """The controller flies the state 0.1 s ahead on the reference of that later time;
    the sample itself is scored against the reference of its own time (scoring it
    against the later one would add the 2.5 m flown meanwhile to every error)."""
    from companion.controllers.base import make_controller
    from companion.flight_loop import FlightLoop
    from companion.trajectories import load_trajectory

    states = _loiter_states(2.0)
    s = states[-1]
    path = load_trajectory("circle").anchored(s.north_m, s.east_m, s.course_rad, s.time_s)
    loop = FlightLoop(make_controller("mfpc-l1"), path)
    ahead = predict(s, 0.1)
    loop.command_for(ahead, s)
    loop.score_pending()
    own = path.reference(s.time_s, loop._preview_s)
    assert (loop.last.ref_north_m, loop.last.ref_east_m) == (own.north_m, own.east_m)
    assert loop.last.error_m == pytest.approx(
        math.hypot(s.north_m - own.north_m, s.east_m - own.east_m))
    later = path.reference(ahead.time_s, loop._preview_s)
    assert math.hypot(later.north_m - own.north_m, later.east_m - own.east_m) > 2.0
