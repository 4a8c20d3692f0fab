"""Beyond the paper: every controller, on its frozen no-wind gains, in seeded turbulence.

    python -m tools.robustness [--intensity light|moderate|severe] [--seeds N]
                               [--controllers pid,...] [--duration S] [--gains FILE]
                               [--json FILE]

Flies the paper's circle from Table II in Dryden turbulence (sim_vehicle/wind.py), one
flight per controller for each seed 1..N, and prints, per controller, the mean and the
worst whole-run RMSE over the seeds, the mean RMSE after 20 s and the mean cross-track
RMSE. One seed is one gust history, the same for every controller. Nothing here was
tuned in turbulence: the gains are the ones the no-wind search froze.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

from companion.controllers.gains import load_gains
from companion.trajectories import load_trajectory
from mavlink_bridge.errors import FwUavError
from sim_vehicle.wind import DRYDEN_SIGMAS
from tools.reproduce import DEFAULT_CONTROLLERS, check_duration, fly, parse_controllers


def study(controllers: list[str], intensity: str, seeds: int, duration_s: float,
          gains_file: str | None = None) -> dict[str, dict[str, float]]:
    """Per controller: mean/worst RMSE, mean settled and cross-track RMSE over seeds."""
    out: dict[str, dict[str, float]] = {}
    for name in controllers:
        gains = load_gains(gains_file, controller=name)
        runs = [fly(name, load_trajectory("circle"), f"dryden:{intensity},{seed}",
                    duration_s, gains).result for seed in range(1, seeds + 1)]
        out[name] = {
            "rmse_m_mean": statistics.mean(r.rmse_m for r in runs),
            "rmse_m_worst": max(r.rmse_m for r in runs),
            "rmse_settled_m_mean": statistics.mean(r.rmse_settled_m for r in runs),
            "xtrack_rmse_m_mean": statistics.mean(r.xtrack_rmse_m for r in runs),
            "diverged": sum(r.diverged for r in runs),
            "seeds": seeds,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tools.robustness", description=__doc__.splitlines()[0])
    p.add_argument("--intensity", choices=sorted(DRYDEN_SIGMAS), default="moderate")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS))
    p.add_argument("--duration", type=float, default=160.0, metavar="S")
    p.add_argument("--gains", metavar="FILE", help="gains TOML on top of config/gains.toml")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    try:
        if not 1 <= args.seeds <= 100:
            raise FwUavError(f"--seeds: must be in [1, 100], got {args.seeds}")
        check_duration(args.duration)
        controllers = parse_controllers(args.controllers)
        for name in controllers:
            load_gains(args.gains, controller=name)
    except FwUavError as exc:
        sys.stderr.write(f"tools.robustness: error: {exc}\n")
        return 2
    rows = study(controllers, args.intensity, args.seeds, args.duration, args.gains)
    print(f"circle in Dryden {args.intensity} turbulence, seeds 1..{args.seeds}, "
          f"{args.duration:g} s, frozen no-wind gains")
    print(f"{'controller':<9} {'RMSE mean':>10} {'worst':>8} {'>20s mean':>10} "
          f"{'xtrack mean':>12} {'diverged':>9}")
    for name, r in rows.items():
        print(f"{name:<9} {r['rmse_m_mean']:10.4f} {r['rmse_m_worst']:8.4f} "
              f"{r['rmse_settled_m_mean']:10.4f} {r['xtrack_rmse_m_mean']:12.4f} "
              f"{r['diverged']:9d}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(
            {"intensity": args.intensity, "controllers": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
