"""fw-identify: fly an excitation, or fit the airframe file fw-sim reads from a flight log.

    fw-identify --connect URL --tlog FLIGHT.tlog [--dry-run] [--fence R[,LO,HI]] ...
    fw-identify FLIGHT.tlog|.ulg|.bin --mass KG --out AIRFRAME.toml [--base FILE]
                [--servo-map A,E,T,R] [--json FILE]
    fw-identify --connect URL --tlog FLIGHT.tlog --mass KG --out AIRFRAME.toml

The first flies, from the hold mode, the 3-2-1-1s and doublets of
fwuav_tools/identify_excitation.py in roll, pitch and wingbeat through attitude setpoints,
with the companion's safety rules (fw-companion's checks, takeover, hand-back, --dry-run,
--fence), and records the .tlog with ATTITUDE, LOCAL_POSITION_NED, VFR_HUD and
SERVO_OUTPUT_RAW asked at 100 Hz (SET_MESSAGE_INTERVAL; refused when not accepted, and
the excitation does not start when they do not arrive at that rate). The second fits
the lift, drag and pitching-moment derivatives, the wingbeat's force per Hz (kx, kz) and
the actuators' lags (fwuav_tools/identify_fit.py) and writes a complete airframe file
(fw-sim --params, fw-tune --params): the fitted values with their 95 % confidence
intervals as comments, the rest from --base (default: the nominal airframe). With both
it flies, then fits. docs/identify.md has the procedure.

Exit status: 0 done; 2 bad option, or a log that cannot identify the airframe (the
message names what is missing; no file is written); 3, 4, 5, 7, 8 as fw-companion's
(4 also: the excitation stopped before its end).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
from dataclasses import fields

from companion.cli import DEFAULT_CONNECT, EXIT_USAGE, positive_float, system_id_arg
from fwuav_tools.identify_fit import BAND_HZ, FitResult, fit_airframe
from mavlink_bridge.core.cli_common import ToolParser, require_extra
from mavlink_bridge.core.errors import FwUavError
from mavlink_bridge.dialects.autopilots import AUTOPILOT_CHOICES
from mavlink_bridge.dialects.servo_outputs import ServoMap
from sim_vehicle.params import AirframeParams, load_params

PROG = "fw-identify"


def build_parser() -> argparse.ArgumentParser:
    doc = __doc__ or ""
    p = ToolParser(prog=PROG, description=doc.splitlines()[0],
                   epilog=doc[doc.index("Exit status:"):])
    p.add_argument("log", nargs="?", metavar="LOG",
                   help="a .tlog, PX4 ULog (.ulg) or DataFlash (.bin) flight log to fit")
    p.add_argument("--mass", type=float, metavar="KG", help="the vehicle's mass (kg)")
    p.add_argument("--out", metavar="AIRFRAME.toml", help="write the fitted airframe here")
    p.add_argument("--base", metavar="FILE",
                   help="airframe TOML with the inertia, geometry, limits and lateral "
                        "derivatives (default: the nominal airframe)")
    p.add_argument("--servo-map", default="1,2,3,4", metavar="A,E,T,R",
                   help="servo channels of aileron, elevator, wingbeat (throttle), rudder "
                        "(default 1,2,3,4: ArduPlane's)")
    p.add_argument("--band", type=float, default=BAND_HZ, metavar="HZ",
                   help=f"low-pass both sides of the equations at HZ (default {BAND_HZ:g}; "
                        "lower on a noisy log; 0: off)")
    p.add_argument("--json", metavar="FILE", help="write the estimates as JSON (- for stdout)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="plot the measured and fitted forces and moment (needs matplotlib)")
    f = p.add_argument_group("flying the excitation")
    f.add_argument("--connect", metavar="URL",
                   help=f"autopilot connection string (fw-companion's; e.g. {DEFAULT_CONNECT})")
    f.add_argument("--tlog", metavar="FILE", help="record the flight here (needed to fly)")
    f.add_argument("--repeats", type=int, default=1, metavar="N",
                   help="fly the input sequence N times (default 1, 47 s; more on a noisy "
                        "vehicle: the bounds shrink as 1/sqrt(N))")
    f.add_argument("--autopilot", default="auto", choices=AUTOPILOT_CHOICES)
    f.add_argument("--from-modes", metavar="MODE[,MODE]",
                   help="modes it may take the vehicle from (default: the hold mode)")
    f.add_argument("--handback-mode", metavar="MODE")
    f.add_argument("--dry-run", action="store_true",
                   help="check and print the setpoints it would send; send none")
    f.add_argument("--fence", metavar="RADIUS_M[,ALT_MIN_M,ALT_MAX_M]",
                   help="end the flight and hand back when it leaves this (fw-companion's)")
    f.add_argument("--min-altitude", type=float, default=30.0, metavar="M",
                   help="refuse to engage below this altitude above home (default 30)")
    f.add_argument("--min-airspeed", type=float, default=10.0, metavar="M/S")
    f.add_argument("--rate", type=positive_float, default=100.0, metavar="HZ",
                   help="stream and setpoint rate (default 100)")
    f.add_argument("--timeout", type=positive_float, default=10.0, metavar="S")
    f.add_argument("--lockstep", action="store_true",
                   help="answer every position sample with a HEARTBEAT once acted on, for "
                        "an emulator in lockstep (fw-sim --lockstep), as fw-companion "
                        "--lockstep")
    f.add_argument("--attitude-gains", metavar="FILE",
                   help="keys over companion/config/attitude_loop.toml (the hold)")
    f.add_argument("--sysid", type=system_id_arg, default=None, metavar="N",
                   help="our MAVLink system id (default: the vehicle's, as an onboard "
                        "computer takes it; component 191)")
    return p


def _check_args(args: argparse.Namespace) -> None:
    if args.connect is None and args.log is None:
        raise FwUavError("give a LOG to fit, or --connect URL --tlog FILE to fly")
    if args.connect is not None and args.log is not None:
        raise FwUavError("give a LOG or --connect, not both (with --connect the fit reads "
                         "--tlog)")
    if args.connect is not None and args.tlog is None:
        raise FwUavError("--connect needs --tlog FILE: the flight is for its log")
    fitting = args.log is not None or args.mass is not None or args.out is not None
    if fitting and (args.mass is None or args.out is None):
        raise FwUavError("fitting needs --mass KG and --out AIRFRAME.toml")
    if not (math.isfinite(args.band) and args.band >= 0.0) or args.repeats < 1:
        raise FwUavError("--band must be >= 0 Hz and --repeats >= 1")
    if args.mass is not None and not (math.isfinite(args.mass) and args.mass > 0.0):
        raise FwUavError(f"--mass: must be a mass > 0 kg, got {args.mass:g}")
    if args.out is not None:
        parent = pathlib.Path(args.out).resolve().parent
        if not parent.is_dir():
            raise FwUavError(f"--out {args.out}: no such directory {parent}")


def airframe_toml(result: FitResult, log: str, base: str | None) -> str:
    """The complete airframe file: fitted values with their bounds, the rest from base."""
    rx, rz, rm = result.residual_rms
    sx, sz, sm = result.fit_share
    lines = [f"# Airframe identified by fw-identify from {log} ({result.samples} samples, "
             f"{result.duration_s:.0f} s).",
             f"# Residual RMS: Fx {rx:.3g} N, Fz {rz:.3g} N, My {rm:.3g} N m "
             f"(R^2 {sx:.4f}, {sz:.4f}, {sm:.4f}).",
             "# Fitted values carry their 95 % confidence interval; the others are from "
             + (base or "the nominal airframe (sim_vehicle/params.py)") + ".", ""]
    fitted = {e.name: e for e in result.estimates}
    for f in fields(AirframeParams):
        value = getattr(result.params, f.name)
        line = f"{f.name} = {float(value)!r}"
        e = fitted.get(f.name)
        if f.name == "mass_kg":
            line += "  # given (--mass)"
        elif e is not None and e.fitted:
            line += f"  # +- {e.ci95:.3g} (95 %)"
        elif e is not None:
            line += "  # held at the base value: not identifiable from this log"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _print_table(result: FitResult, base: AirframeParams) -> None:
    print(f"{'parameter':<14} {'value':>11} {'95 % CI':>10} {'rel':>7} {'base':>10}")
    for e in result.estimates:
        ci = f"{e.ci95:10.3g}" if e.fitted else "      held"
        rel = f"{e.ci_rel * 100:6.2f}%" if e.fitted else "      -"
        print(f"{e.name:<14} {e.value:11.5g} {ci} {rel} {getattr(base, e.name):10.5g}")
    rx, rz, rm = result.residual_rms
    print(f"residual RMS: Fx {rx:.3g} N, Fz {rz:.3g} N, My {rm:.3g} N m; "
          f"{result.samples} samples, rates " + ", ".join(
              f"{k} {v:.0f} Hz" for k, v in result.rates_hz.items()))


def fit_log(path: str, mass_kg: float, out: str, base_path: str | None,
            servo_map: ServoMap, json_path: str | None = None,
            plot_path: str | None = None, band_hz: float = BAND_HZ) -> FitResult:
    """Read, align, fit, then write `out` (nothing is written if anything fails)."""
    from fwuav_tools.identify_logs import align, read_log

    base = load_params(base_path)
    result = fit_airframe(align(read_log(path), servo_map), mass_kg, base, band_hz)
    _print_table(result, base)
    text = airframe_toml(result, path, base_path)
    load_params_text_check(text)
    if json_path is not None:
        report = {"log": path, "samples": result.samples, "rates_hz": result.rates_hz,
                  "residual_rms": result.residual_rms, "fit_share": result.fit_share,
                  "held": result.held, "estimates": {
                      e.name: {"value": e.value, "ci95": e.ci95 if e.fitted else None}
                      for e in result.estimates}}
        data = json.dumps(report, indent=2) + "\n"
        if json_path == "-":
            sys.stdout.write(data)
        else:
            pathlib.Path(json_path).write_text(data, encoding="utf-8")
    if plot_path is not None:
        from fwuav_tools.identify_plot import plot_fit

        plot_fit(plot_path, result, f"{path}: fitted forces and moment")
    pathlib.Path(out).write_text(text, encoding="utf-8")
    print(f"{PROG}: wrote {out}", file=sys.stderr)
    return result


def load_params_text_check(text: str) -> AirframeParams:
    """The written text read back as fw-sim reads it (a bad value fails before writing)."""
    from sim_vehicle.params import tomllib

    return AirframeParams(**tomllib.loads(text))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
        servo_map = ServoMap.parse(args.servo_map)
        if args.base is not None:
            load_params(args.base)
        if args.mass is not None:  # before any flight: the fit will need it
            require_extra("scipy", "identify", "fw-identify's fit")
        if args.plot is not None:
            require_extra("matplotlib", "plot", "fw-identify --plot")
        plan = None
        if args.connect is not None:
            from fwuav_tools.identify_excitation import ExcitationPlan

            plan = ExcitationPlan(repeats=args.repeats)
    except FwUavError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return EXIT_USAGE
    if plan is not None:
        from fwuav_tools.identify_flight import fly_excitation

        try:
            status = fly_excitation(args, plan)
        except FwUavError as exc:
            sys.stderr.write(f"{PROG}: error: {exc}\n")
            return EXIT_USAGE
        if status or args.dry_run or args.mass is None:
            return status
    try:
        fit_log(args.log or args.tlog, args.mass, args.out, args.base, servo_map, args.json,
                args.plot, args.band)
    except FwUavError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
