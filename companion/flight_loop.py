"""The flight loop: telemetry -> controller -> setpoint, timed and scored.

One loop for every transport: `FlightLoop.on_state(state)` takes a vehicle sample,
steps the controller on the trajectory's reference at the sample's own time, times
the controller on the wall clock, scores the tracking error and returns the command.
`fly_in_process` drives it against the in-process emulator (fw-reproduce, fw-bench);
the MAVLink companion drives the very same object from LOCAL_POSITION_NED samples.

Scores: the error is the horizontal distance to the reference point at the same time
(the paper's RMSE); the cross-track error is the distance to the nearest path point.
"""

from __future__ import annotations

import math
import statistics
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from companion.controllers.base import Controller
from companion.trajectories import ReferencePoint, Trajectory
from mavlink_bridge.core.vocabulary import AttitudeCommand, GuidanceCommand, VehicleState

DIVERGED_M = 500.0
"""An error beyond this (or a non-finite state) ends a flight as diverged."""


class InProcessVehicle(Protocol):
    """The emulator's in-process face, as the flight loop needs it (no import of it)."""

    dt: float

    def reset(self) -> VehicleState: ...

    def step(self, command: GuidanceCommand | AttitudeCommand) -> VehicleState: ...


@dataclass(slots=True)
class TrackingSample:
    """One scored sample: where the vehicle was, where it should have been, the cost.

    A value, never mutated; not `frozen` because one is built per step and a frozen
    dataclass costs six times as much to construct (VehicleState says more).
    """

    time_s: float
    north_m: float
    east_m: float
    altitude_m: float
    ref_north_m: float
    ref_east_m: float
    ref_altitude_m: float
    error_m: float
    xtrack_m: float
    compute_us: float


@dataclass
class TrackingStats:
    """Running sums for RMSE, settled RMSE, cross-track RMSE, max error, compute.

    The settled RMSE takes the samples settle_s or more after `t0_s`: the first sample,
    or the first one after FlightLoop.restart (control taken again)."""

    settle_s: float = 20.0
    t0_s: float | None = None
    n: int = 0
    n_settled: int = 0
    sq: float = 0.0
    sq_settled: float = 0.0
    sq_xtrack: float = 0.0
    max_err_m: float = 0.0
    compute_us: array = field(default_factory=lambda: array("d"))
    """Per step, 8 bytes each (a list of floats would take four times that)."""

    def add(self, s: TrackingSample) -> None:
        if self.t0_s is None:
            self.t0_s = s.time_s
        self.n += 1
        self.sq += s.error_m * s.error_m
        self.sq_xtrack += s.xtrack_m * s.xtrack_m
        self.max_err_m = max(self.max_err_m, s.error_m)
        if s.time_s - self.t0_s >= self.settle_s:
            self.n_settled += 1
            self.sq_settled += s.error_m * s.error_m
        self.compute_us.append(s.compute_us)

    @property
    def rmse_m(self) -> float:
        return math.sqrt(self.sq / self.n) if self.n else math.nan

    @property
    def rmse_settled_m(self) -> float:
        return math.sqrt(self.sq_settled / self.n_settled) if self.n_settled else math.nan

    @property
    def xtrack_rmse_m(self) -> float:
        return math.sqrt(self.sq_xtrack / self.n) if self.n else math.nan

    def compute_percentiles(self) -> tuple[float, float]:
        """Median and 99th percentile of the controller's compute time (us)."""
        if not self.compute_us:
            return math.nan, math.nan
        ordered = sorted(self.compute_us)
        p99 = ordered[min(len(ordered) - 1, math.ceil(0.99 * len(ordered)) - 1)]
        return statistics.median(ordered), p99


Pending = tuple[VehicleState, ReferencePoint, float]
"""A stepped sample's scoring: the state scored, its reference, the compute time (us)."""


class FlightLoop:
    """Steps a controller on each sample and scores it against the trajectory."""

    def __init__(self, controller: Controller, trajectory: Trajectory, *,
                 settle_s: float = 20.0, keep_samples: bool = False,
                 xtrack: bool = True, diverged_m: float = DIVERGED_M) -> None:
        self.controller = controller
        self.diverged_m = diverged_m
        self._preview_s = controller.preview_s  # fixed by the controller's gains
        self.trajectory = trajectory
        self.stats = TrackingStats(settle_s=settle_s)
        self.samples: list[TrackingSample] | None = [] if keep_samples else None
        self.xtrack = xtrack
        self.diverged = False
        self.last: TrackingSample | None = None
        self._started = False
        self._pending: Pending | None = None

    def on_state(self, state: VehicleState, truth: VehicleState | None = None
                 ) -> GuidanceCommand:
        """The command for this sample, scored (the first sample also resets the
        controller). `truth`, where known (in-process, with sensor noise), is what the
        vehicle really did: it is scored instead of the reported state."""
        command = self.command_for(state, truth)
        self.controller.catch_up()
        self.score_pending()
        return command

    def command_for(self, state: VehicleState, truth: VehicleState | None = None
                    ) -> GuidanceCommand:
        """The command for this sample, its scoring left for score_pending(): a loop
        that sends the command first keeps the scoring (the cross-track search, ~20 %
        of a step) out of its latency. `truth` is scored against the reference at its
        own time (a state predicted ahead is flown on the reference of its later time)."""
        if self._pending is not None:
            self.score_pending()
        ref = self.trajectory.reference(state.time_s, self._preview_s)
        if not self._started:
            self.controller.reset(state, ref)
            self._started = True
        t0 = time.perf_counter()
        command = self.controller.step(state, ref)
        compute_us = (time.perf_counter() - t0) * 1e6
        if truth is None:
            self._pending = (state, ref, compute_us)
        else:  # scored at its own time: a predicted state is flown at a later one
            scored_ref = ref if truth.time_s == state.time_s else self.trajectory.reference(
                truth.time_s, self._preview_s)
            self._pending = (truth, scored_ref, compute_us)
        return command

    def score_pending(self) -> None:
        """Score the last command_for() sample (updates last, stats and diverged)."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self._score(*pending)

    def take_pending(self) -> Pending | None:
        """The last command_for() sample's score, unscored, for score() later: a sample
        flown while it is not known whether the vehicle flies the companion's setpoints
        (the mode after a link silence) is scored only once that is known."""
        pending, self._pending = self._pending, None
        return pending

    def score(self, pending: Pending) -> None:
        """Score a sample take_pending() held back."""
        self._score(*pending)

    def restart(self, trajectory: Trajectory) -> None:
        """Fly another trajectory from the next sample on (control taken again): the
        controller is reset on that sample as on the first, and the settled score
        starts settle_s after it; the scores so far are kept."""
        self.score_pending()
        self.trajectory = trajectory
        self._started = False
        self.stats.t0_s = None

    def _score(self, state: VehicleState, ref: ReferencePoint, compute_us: float) -> None:
        err = math.hypot(state.north_m - ref.north_m, state.east_m - ref.east_m)
        xt = err
        if self.xtrack:
            xt = self.trajectory.cross_track_m(state.north_m, state.east_m, state.time_s)
        sample = TrackingSample(state.time_s, state.north_m, state.east_m, state.altitude_m,
                                ref.north_m, ref.east_m, ref.altitude_m, err, xt, compute_us)
        self.last = sample
        self.stats.add(sample)
        if self.samples is not None:
            self.samples.append(sample)
        if not math.isfinite(err) or err > self.diverged_m:
            self.diverged = True


@dataclass(frozen=True, slots=True)
class FlightResult:
    """What a flight measured; `as_dict` is the fw-reproduce JSON row."""

    rmse_m: float
    rmse_settled_m: float
    xtrack_rmse_m: float
    max_err_m: float
    compute_us_median: float
    compute_us_p99: float
    wall_s: float
    sim_s: float
    steps: int
    diverged: bool

    def as_dict(self) -> dict[str, float | int | bool]:
        return {name: getattr(self, name) for name in self.__slots__}  # type: ignore[attr-defined]


def result_of(loop: FlightLoop, wall_s: float, sim_s: float) -> FlightResult:
    med, p99 = loop.stats.compute_percentiles()
    s = loop.stats
    return FlightResult(s.rmse_m, s.rmse_settled_m, s.xtrack_rmse_m, s.max_err_m, med, p99,
                        wall_s, sim_s, s.n, loop.diverged)


def fly_in_process(
    vehicle: InProcessVehicle, loop: FlightLoop, duration_s: float,
    on_sample: Callable[[TrackingSample], None] | None = None,
) -> FlightResult:
    """Fly `loop` against an in-process vehicle (`reset()`/`step(command)`) for a duration.

    The controller steps on every emulator step (every dt of vehicle time), as it would
    on every telemetry sample over MAVLink at the emulator's rate. It sees the reported
    state; a vehicle with a `true_state()` (the emulator) has the true one scored (they
    differ only with sensor noise or latency).
    """
    state = vehicle.reset()
    truth: Callable[[], VehicleState] | None = getattr(vehicle, "true_state", None)
    t_start = state.time_s
    t0 = time.perf_counter()
    steps = round(duration_s / vehicle.dt)
    for _ in range(steps):
        command = loop.on_state(state, None if truth is None else truth())
        if on_sample is not None and loop.last is not None:
            on_sample(loop.last)
        if loop.diverged:
            break
        state = vehicle.step(command)
    return result_of(loop, time.perf_counter() - t0, state.time_s - t_start)
