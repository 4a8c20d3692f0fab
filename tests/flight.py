"""Closed-loop flights for controller tests: plant + controller + trajectory -> errors."""

from __future__ import annotations

import functools
import math
import pathlib
from dataclasses import dataclass, field

from companion.controllers.base import Controller
from companion.controllers.gains import Gains, gains_from_dict
from companion.trajectories import SegmentPath

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

GAINS_FILE = pathlib.Path(__file__).with_name("controller_gains.toml")


@functools.cache
def reference_gains() -> Gains:
    """The pinned gains of the controller tests (tests/controller_gains.toml), so that
    they test the controllers, not the last tuning of companion/config/gains.toml."""
    return gains_from_dict(tomllib.loads(GAINS_FILE.read_text(encoding="utf-8")))


@dataclass
class FlightResult:
    """Errors of one flight (m): position vs the timed reference, and distance to path."""

    position_rmse_m: float
    cross_track_rmse_m: float
    position_max_m: float
    cross_track_max_m: float
    steps: int
    phi_history: list[tuple[float, ...]] = field(default_factory=list)


def fly(controller: Controller, plant, trajectory: SegmentPath, duration_s: float, *,
        skip_s: float = 0.0, record_phi: bool = False) -> FlightResult:
    """Fly `duration_s`; errors are accumulated after `skip_s` (the start transient)."""
    state = plant.reset()
    ref = trajectory.reference(state.time_s)
    controller.reset(state, ref)
    n = 0
    sum_p = sum_c = max_p = max_c = 0.0
    phis: list[tuple[float, ...]] = []
    steps = round(duration_s / plant.dt)
    for _ in range(steps):
        cmd = controller.step(state, ref)
        state = plant.step(cmd)
        ref = trajectory.reference(state.time_s)
        if record_phi:
            phis.append(controller.data.ppd.phi)  # type: ignore[attr-defined]
        if state.time_s < skip_s:
            continue
        ep = math.hypot(ref.north_m - state.north_m, ref.east_m - state.east_m)
        near = trajectory.closest(state.north_m, state.east_m, state.time_s)
        ec = math.hypot(near.north_m - state.north_m, near.east_m - state.east_m)
        sum_p += ep * ep
        sum_c += ec * ec
        max_p, max_c = max(max_p, ep), max(max_c, ec)
        n += 1
    return FlightResult(math.sqrt(sum_p / max(n, 1)), math.sqrt(sum_c / max(n, 1)), max_p, max_c,
                        steps, phis)
