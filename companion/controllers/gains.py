"""All controller gains, typed, from one TOML file (config/gains.toml).

`load_gains()` reads the project's file; `load_gains(path)` reads that file on top of
it, so a user file may set only the keys it changes. Every section and key is checked:
an unknown one, a missing one or a value out of range raises ConfigError naming it.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, fields
from typing import Any, get_type_hints

from mavlink_bridge.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

DEFAULT_GAINS_PATH = pathlib.Path(__file__).resolve().parents[2] / "config" / "gains.toml"

Matrix2 = tuple[tuple[float, float], tuple[float, float]]


def _check(cond: bool, key: str, why: str) -> None:
    if not cond:
        raise ConfigError(f"gains {key}: {why}")


@dataclass(frozen=True, slots=True)
class LimitGains:
    """Bounds every controller respects (the QPs as constraints, all at the output)."""

    airspeed_min_mps: float
    airspeed_max_mps: float
    airspeed_rate_max_mps2: float
    course_rate_max_radps: float
    dt_max_s: float
    airspeed_lead_max_mps: float  # |command - measured airspeed| bound; 0 = off
    airspeed_rate_ground_frame: bool  # the rate bound on the ground speed the command asks

    def __post_init__(self) -> None:
        _check(0.0 < self.airspeed_min_mps < self.airspeed_max_mps, "limits.airspeed_min_mps",
               "must be > 0 and below airspeed_max_mps")
        _check(self.airspeed_rate_max_mps2 > 0.0, "limits.airspeed_rate_max_mps2", "must be > 0")
        _check(self.course_rate_max_radps > 0.0, "limits.course_rate_max_radps", "must be > 0")
        _check(self.dt_max_s > 0.0, "limits.dt_max_s", "must be > 0")
        _check(self.airspeed_lead_max_mps >= 0.0, "limits.airspeed_lead_max_mps",
               "must be >= 0 (0 = off)")


@dataclass(frozen=True, slots=True)
class PidGains:
    """Lateral position PID around the reference's feed-forward (path-frame errors)."""

    sample_period_s: float
    along_kp: float
    along_ki: float
    along_kd: float
    cross_kp: float
    cross_ki: float
    cross_kd: float
    along_integral_max_ms: float
    cross_integral_max_ms: float
    course_offset_max_rad: float


@dataclass(frozen=True, slots=True)
class PpdGains:
    """Pseudo-partial-derivative estimator, eq (12), and its reset rule.

    phi0_per_s is the initial PPD matrix divided by the sample period: rows are the
    along- and cross-track displacement, columns the airspeed and course inputs.
    """

    eta: float
    mu: float
    epsilon: float
    phi0_per_s: Matrix2
    diag_min_ratio: float
    diag_max_ratio: float
    offdiag_max_ratio: float

    def __post_init__(self) -> None:
        _check(0.0 < self.eta <= 2.0, "ppd.eta", "must be in (0, 2]")
        _check(self.mu > 0.0, "ppd.mu", "must be > 0")
        _check(self.epsilon >= 0.0, "ppd.epsilon", "must be >= 0")
        _check(self.phi0_per_s[0][0] > 0.0 and self.phi0_per_s[1][1] > 0.0,
               "ppd.phi0_per_s", "diagonal must be > 0")
        _check(0.0 < self.diag_min_ratio < 1.0 < self.diag_max_ratio, "ppd.diag_min_ratio",
               "need 0 < diag_min_ratio < 1 < diag_max_ratio")
        _check(self.offdiag_max_ratio > 0.0, "ppd.offdiag_max_ratio", "must be > 0")


@dataclass(frozen=True, slots=True)
class MfacGains:
    """CFDL-MFAC control law, eq (11)."""

    sample_period_s: float
    rho_airspeed: float
    rho_course: float
    lam: float
    convergence_time_s: float


@dataclass(frozen=True, slots=True)
class MfpcGains:
    """Rolling optimisation shared by MFPC-PD and MFPC-L1, eqs (13)-(16)."""

    sample_period_s: float
    prediction_step_s: float
    horizon: int
    q_along: float
    q_cross: float
    r_airspeed: float
    r_course: float
    s_airspeed: float
    s_course: float
    course_deviation_max_rad: float
    osqp_eps: float
    predict_from_airspeed: bool

    def __post_init__(self) -> None:
        _check(1 <= self.horizon <= 50, "mfpc.horizon", "must be in [1, 50]")
        _check(0.0 < self.course_deviation_max_rad <= 3.0, "mfpc.course_deviation_max_rad",
               "must be in (0, 3]")
        _check(self.prediction_step_s >= self.sample_period_s, "mfpc.prediction_step_s",
               "must be >= sample_period_s")
        _check(min(self.s_airspeed, self.s_course) >= 0.0, "mfpc.s_airspeed",
               "increment weights must be >= 0")
        _check(min(self.q_along, self.q_cross) >= 0.0, "mfpc.q_along", "weights must be >= 0")
        _check(min(self.r_airspeed, self.r_course) > 0.0, "mfpc.r_airspeed",
               "input weights must be > 0")
        _check(0.0 < self.osqp_eps < 1.0, "mfpc.osqp_eps", "must be in (0, 1)")


@dataclass(frozen=True, slots=True)
class MfpcPdGains:
    """Lateral-offset PD feedback correction, eqs (17)-(18).

    Rows: airspeed (m/s per m; per m/s for kd), course (rad per m; per m/s for kd);
    columns: along-track, cross-track error.
    """

    kp: Matrix2
    kd: Matrix2


@dataclass(frozen=True, slots=True)
class MfpcL1Gains:
    """L1 feedback correction, eqs (19)-(25)."""

    l1_m: float
    kp_airspeed: float
    kd_airspeed: float
    p_min: float
    course_lead_max_rad: float
    turn_preview_s: float

    def __post_init__(self) -> None:
        _check(self.l1_m > 0.0, "mfpc_l1.l1_m", "must be > 0")
        _check(0.0 <= self.turn_preview_s <= 10.0, "mfpc_l1.turn_preview_s",
               "must be in [0, 10] s")
        _check(0.0 < self.p_min <= 1.0, "mfpc_l1.p_min", "must be in (0, 1]")
        _check(0.0 < self.course_lead_max_rad <= 3.0, "mfpc_l1.course_lead_max_rad",
               "must be in (0, 3]")


@dataclass(frozen=True, slots=True)
class MpcGains:
    """Model-based MPC: point-mass kinematics with first-order airspeed/course lags."""

    sample_period_s: float
    prediction_step_s: float
    horizon: int
    tau_airspeed_s: float
    tau_course_s: float
    disturbance_time_s: float
    estimate_airspeed_bias: bool
    path_preview: bool
    q_along: float
    q_cross: float
    r_airspeed: float
    r_course: float
    s_airspeed: float
    s_course: float
    osqp_eps: float

    def __post_init__(self) -> None:
        _check(1 <= self.horizon <= 50, "mpc.horizon", "must be in [1, 50]")
        _check(min(self.tau_airspeed_s, self.tau_course_s) > 0.0, "mpc.tau_airspeed_s",
               "time constants must be > 0")
        _check(min(self.r_airspeed, self.r_course) > 0.0, "mpc.r_airspeed",
               "input weights must be > 0")
        _check(0.0 < self.osqp_eps < 1.0, "mpc.osqp_eps", "must be in (0, 1)")


@dataclass(frozen=True, slots=True)
class Gains:
    """Every section of gains.toml."""

    limits: LimitGains
    pid: PidGains
    ppd: PpdGains
    mfac: MfacGains
    mfpc: MfpcGains
    mfpc_pd: MfpcPdGains
    mfpc_l1: MfpcL1Gains
    mpc: MpcGains


SHARED_SECTIONS = ("ppd", "mfpc")
"""Sections several controllers read; a controller's own values of them live in
sub-tables of its section, e.g. [mfpc_l1.mfpc], so tuning one never retunes another."""

CONTROLLER_SECTIONS = {"pid": "pid", "mfac": "mfac", "mfpc-pd": "mfpc_pd",
                       "mfpc-l1": "mfpc_l1", "mpc": "mpc"}


def load_gains(path: str | pathlib.Path | None = None, controller: str | None = None) -> Gains:
    """The project's gains, with the keys of `path` (if given) replacing theirs.

    With `controller` (a registry name), that controller's own values of the shared
    sections ([<its section>.ppd], [<its section>.mfpc]) replace the shared ones.
    """
    data = _read(DEFAULT_GAINS_PATH)
    if path is not None:
        for section, table in _read(pathlib.Path(path)).items():
            if section not in data:
                raise ConfigError(f"gains {path}: unknown section [{section}] "
                                  f"(expected: {', '.join(data)})")
            if not isinstance(table, dict):
                raise ConfigError(f"gains {path}: [{section}] must be a table")
            data[section] = {**data[section], **table}
    return gains_from_dict(resolve_shared(data, controller))


def resolve_shared(data: dict[str, Any], controller: str | None) -> dict[str, Any]:
    """Parsed gains with per-controller shared sub-tables applied (for `controller`)
    and removed (for every other one)."""
    out = {name: dict(table) if isinstance(table, dict) else table
           for name, table in data.items()}
    own = CONTROLLER_SECTIONS.get(controller or "")
    if controller is not None and own is None:
        raise ConfigError(f"gains: unknown controller {controller!r}")
    for section in CONTROLLER_SECTIONS.values():
        table = out.get(section)
        if not isinstance(table, dict):
            continue
        for shared in SHARED_SECTIONS:
            sub = table.pop(shared, None)
            if sub is None:
                continue
            if not isinstance(sub, dict):
                raise ConfigError(f"gains [{section}.{shared}]: must be a table")
            if section == own:
                out[shared] = {**out[shared], **sub}
    return out


def gains_from_dict(data: dict[str, Any]) -> Gains:
    """Build and validate from parsed TOML (all sections and keys required)."""
    kwargs = {}
    hints = get_type_hints(Gains)
    for f in fields(Gains):
        if f.name not in data:
            raise ConfigError(f"gains: missing section [{f.name}]")
        kwargs[f.name] = _section(f.name, hints[f.name], data[f.name])
    for name in data:
        if name not in kwargs:
            raise ConfigError(f"gains: unknown section [{name}] (expected: {', '.join(kwargs)})")
    return Gains(**kwargs)


def _read(path: pathlib.Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"gains {path}: cannot read: {exc}") from None


def _section(name: str, cls: type, table: Any) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"gains [{name}]: must be a table")
    hints = get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ConfigError(f"gains {name}.{key}: unknown key (expected: "
                              f"{', '.join(sorted(known))})")
    values = {}
    for key in known:
        if key not in table:
            raise ConfigError(f"gains {name}.{key}: missing")
        values[key] = _value(f"{name}.{key}", hints[key], table[key])
    return cls(**values)


def _value(key: str, hint: Any, value: Any) -> Any:
    if hint is bool:
        _check(isinstance(value, bool), key, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, "must be an integer")
        return value
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        _check(ok and math.isfinite(value), key, f"must be a finite number, got {value!r}")
        return float(value)
    # Matrix2
    ok = (isinstance(value, list) and len(value) == 2
          and all(isinstance(row, list) and len(row) == 2 for row in value))
    _check(ok, key, "must be a 2x2 matrix [[a, b], [c, d]]")
    rows = tuple(tuple(_value(key, float, v) for v in row) for row in value)
    return (rows[0], rows[1])
