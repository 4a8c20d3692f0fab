"""fw-sim: the flapping-wing autopilot emulator.

`fw-sim --offline` flies the paper's circle in-process and prints its tracking error.
"""

from __future__ import annotations

import argparse
import sys
import time

from mavlink_bridge.errors import FwUavError
from sim_vehicle.offline import fly_offline_circle
from sim_vehicle.params import load_params
from sim_vehicle.wind import parse_wind


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for every bad input
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="fw-sim", description=__doc__.splitlines()[0])
    p.add_argument("--offline", action="store_true",
                   help="fly the paper's circle in-process (no MAVLink) and print the error")
    p.add_argument("--duration", type=float, default=160.0, metavar="S",
                   help="flight time in seconds of simulated time (default 160)")
    p.add_argument("--params", metavar="FILE", help="airframe parameters TOML")
    p.add_argument("--wind", default="none", metavar="SPEC",
                   help="none | steady:SPEED,FROM_DEG | crosswind | "
                        "dryden:light|moderate|severe[,SEED]")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source")
    p.add_argument("--dt", type=float, default=0.01, help="integration step (s)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        params = load_params(args.params)
        wind = parse_wind(args.wind, dt_s=args.dt)
        if not 0.0 < args.duration <= 36000.0:
            raise FwUavError(f"--duration: must be in (0, 36000] s, got {args.duration}")
        if not args.offline:
            raise FwUavError("the MAVLink face is not built in yet: use --offline")
        t0 = time.perf_counter()
        r = fly_offline_circle(args.duration, params, wind, args.seed, args.dt)
        wall = time.perf_counter() - t0
    except FwUavError as exc:
        sys.stderr.write(f"fw-sim: error: {exc}\n")
        return 2
    print(f"circle R=450 m, omega=pi/50, 120 m, wind {wind.spec}: {r.sim_s:.0f} s simulated "
          f"in {wall:.2f} s ({r.sim_s / wall:.0f}x real time)")
    print(f"  position RMSE {r.rmse_m:.3f} m (after 20 s: {r.rmse_settled_m:.4f} m), "
          f"max error {r.max_err_m:.3f} m")
    print(f"  cross-track RMSE {r.xtrack_rmse_m:.3f} m, max after 20 s "
          f"{r.max_xtrack_settled_m:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
