"""Why a control step costs more in flight than in a loop: the same steps after different gaps.

    python -m tools.bench_cold [--controller mfpc-l1] [--rounds 3] [--steps 1200]
                               [--gaps none,sleep_10ms,...]

Records the states and references of an in-process circle flight, then steps a fresh
controller on them, the kind of gap before each step rotating step by step (so that the
host's drift hits every kind alike): none (right after the previous step), a 10 ms
sleep (as the companion waits for its next sample at 100 Hz), a busy 10 ms loop that
touches no memory (the CPU stays at full clock, never idle), a busy 10 ms loop summing
8 MB (the data caches flushed by this process itself), and a busy 10 ms loop running
other Python. Prints per kind and round the median step (us, wall clock), the median and
p99 of its thread CPU time and, for MFPC, the median of the steps that re-estimated the
model; and the host's load average: compare the kinds within a round, not across runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from companion.controllers.base import make_controller
from companion.flight_loop import FlightLoop
from companion.trajectories import ReferencePoint, load_trajectory
from fwuav_tools.bench_controllers import _p99
from mavlink_bridge.core.vocabulary import VehicleState
from sim_vehicle.vehicle import SimVehicle

GAP_S = 0.01
_BIG = np.zeros(8 * 1024 * 1024 // 8)


def _busy(work: Callable[[], object]) -> None:
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < GAP_S:
        work()


def _other_python() -> None:
    table: dict[str, list[int]] = {}
    for i in range(200):
        table[str(i)] = [i] * 3
    sorted(table)


GAPS: dict[str, Callable[[], None] | None] = {
    "none": None,
    "sleep_10ms": lambda: time.sleep(GAP_S),
    "busy_10ms": lambda: _busy(lambda: None),
    "busy_10ms_8MB": lambda: _busy(_BIG.sum),
    "busy_10ms_python": lambda: _busy(_other_python),
}


def recorded(controller: str, steps: int) -> list[tuple[VehicleState, ReferencePoint]]:
    """The (state, reference) pairs of an in-process circle flight of `controller`."""
    loop = FlightLoop(make_controller(controller), load_trajectory("circle"), xtrack=False)
    sim = SimVehicle()
    state, pairs = sim.reset(), []
    for _ in range(steps):
        pairs.append((state, loop.trajectory.reference(state.time_s, ())))
        state = sim.step(loop.on_state(state))
    return pairs


def one_round(controller: str, pairs: list[tuple[VehicleState, ReferencePoint]],
              kinds: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Per kind of gap (the kinds rotating step by step): the median step (us, wall
    clock), the median and p99 of the step's thread CPU time, and for MFPC the median
    CPU time of the steps that re-estimated the model (once per prediction step)."""
    law = make_controller(controller)
    law.reset(*pairs[0])
    kinds = kinds or list(GAPS)
    data = getattr(law, "data", None)  # MFPC's CFDL bookkeeping: counts re-estimations
    wall: dict[str, list[float]] = {k: [] for k in kinds}
    cpu: dict[str, list[float]] = {k: [] for k in kinds}
    model: dict[str, list[float]] = {k: [] for k in kinds}
    for i, (state, ref) in enumerate(pairs[1:]):
        kind = kinds[i % len(kinds)]
        gap = GAPS[kind]
        if gap is not None:
            gap()
        before = data.samples if data is not None else 0
        c0, t0 = time.thread_time_ns(), time.perf_counter()
        law.step(state, ref)
        t1, c1 = time.perf_counter(), time.thread_time_ns()
        wall[kind].append((t1 - t0) * 1e6)
        cpu[kind].append((c1 - c0) / 1e3)
        if data is not None and data.samples != before:
            model[kind].append((c1 - c0) / 1e3)
    out = {}
    for k in kinds:
        row = {"wall": statistics.median(wall[k]), "cpu": statistics.median(cpu[k]),
               "cpu_p99": _p99(cpu[k])}
        if model[k]:
            row["model"] = statistics.median(model[k])
        out[k] = {key: round(v, 1) for key, v in row.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_cold",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="mfpc-l1")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1200)
    parser.add_argument("--gaps", default=",".join(GAPS),
                        help=f"kinds of gap, comma-separated (default: {','.join(GAPS)})")
    args = parser.parse_args(argv)
    kinds = [k for k in args.gaps.split(",") if k]
    unknown = [k for k in kinds if k not in GAPS]
    if unknown or not kinds:
        parser.error(f"--gaps: unknown kind {unknown[0] if unknown else '(none)'}; "
                     f"expected some of {', '.join(GAPS)}")
    pairs = recorded(args.controller, args.steps)
    print(f"load average (1 min) {os.getloadavg()[0]:.2f}")
    print("per kind of gap: median step wall us / thread CPU us median, p99"
          " [median of the steps that re-estimated the model]")
    for rnd in range(args.rounds):
        cells = "  ".join(
            f"{k}={r['wall']}/{r['cpu']},{r['cpu_p99']}"
            + (f"[{r['model']}]" if "model" in r else "")
            for k, r in one_round(args.controller, pairs, kinds).items())
        print(f"round {rnd + 1}: {cells}", flush=True)
    print(f"load average (1 min) {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
