"""Gains files that do what they say: every key read, precedence, refusals by name.

Precedence (companion/controllers/gains.py, docs/tuning.md): project defaults < the
controller's tuned values < the user's file < the command line.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from dataclasses import fields
from typing import Any

import pytest

from companion.controllers import gains as gains_mod
from companion.controllers.base import controller_names, make_controller
from companion.controllers.gains import Gains, load_gains, tomllib
from companion.controllers.registry import CONTROLLER_READS
from companion.flight_loop import FlightLoop, fly_in_process
from companion.trajectories import load_trajectory
from sim_vehicle.vehicle import SimVehicle


class _Recorder:
    """A gains section that notes every attribute a controller reads from it."""

    def __init__(self, name: str, section: Any, seen: set[str]) -> None:
        self._name, self._section, self._seen = name, section, seen

    def __getattr__(self, key: str) -> Any:
        self._seen.add(f"{self._name}.{key}")
        return getattr(self._section, key)


class _RecordedGains:
    def __init__(self, gains: Gains, seen: set[str]) -> None:
        for f in fields(Gains):
            section = getattr(gains, f.name)
            setattr(self, f.name, None if section is None else _Recorder(f.name, section, seen))


def _read_by(name: str) -> set[str]:
    """Every gains field controller `name` reads in a circle flight and an s-curve."""
    seen: set[str] = set()
    recorded = _RecordedGains(load_gains(controller=name), seen)
    for trajectory in ("circle", "s-curve"):
        loop = FlightLoop(make_controller(name, recorded), load_trajectory(trajectory))  # type: ignore[arg-type]
        fly_in_process(SimVehicle(), loop, 25.0)
    return seen


def test_each_controller_reads_every_field_of_the_sections_it_declares() -> None:
    for name in controller_names():
        seen = _read_by(name)
        assert {key.split(".")[0] for key in seen} == set(CONTROLLER_READS[name]), name
        for section in CONTROLLER_READS[name]:
            cls = type(getattr(load_gains(controller=name), section))
            assert {f"{section}.{f.name}" for f in fields(cls)} <= seen, (name, section)


def _leaves(table: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in table.items():
        if isinstance(value, dict):
            out += _leaves(value, (*prefix, key))
        else:
            out.append((*prefix, key))
    return out


def _nudged(value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, list):
        return [_nudged(v) for v in value]
    return value * 0.99 if value else 1e-4  # down: some are at their upper bound


def test_every_key_of_the_project_gains_reaches_some_controller(tmp_path, monkeypatch) -> None:
    """Nudge one key of companion/config/gains.toml at a time: some controller's gains change."""
    text = gains_mod.DEFAULT_GAINS_PATH.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    baseline = {name: load_gains(controller=name) for name in controller_names()}
    path = tmp_path / "gains.toml"
    monkeypatch.setattr(gains_mod, "DEFAULT_GAINS_PATH", path)
    unread = []
    for leaf in _leaves(data):
        nudged = copy.deepcopy(data)
        table = nudged
        for part in leaf[:-1]:
            table = table[part]
        table[leaf[-1]] = _nudged(table[leaf[-1]])
        path.write_text(_toml(nudged), encoding="utf-8")
        if all(load_gains(controller=n) == g for n, g in baseline.items()):
            unread.append(".".join(leaf))
    assert unread == []


def _toml(data: dict[str, Any]) -> str:
    """A TOML text of parsed gains (tables of scalars and matrices, sub-tables)."""
    lines: list[str] = []

    def table(name: str, values: dict[str, Any]) -> None:
        lines.append(f"[{name}]")
        subs = []
        for key, value in values.items():
            if isinstance(value, dict):
                subs.append((f"{name}.{key}", value))
            else:
                lines.append(f"{key} = {json.dumps(value)}")
        for sub in subs:
            table(*sub)

    for name, values in data.items():
        table(name, values)
    return "\n".join(lines) + "\n"


def test_precedence_defaults_tuned_file_command_line(tmp_path) -> None:
    tuned = load_gains(controller="mfpc-l1")
    assert tuned.mfpc.q_along != tomllib.loads(gains_mod.DEFAULT_GAINS_PATH.read_text()).get(
        "mfpc", {}).get("q_along")  # the tuned value, not a plain default
    f = tmp_path / "mine.toml"
    f.write_text("[mfpc]\nq_along = 10\n[ppd]\neta = 0.5\n")
    mine = load_gains(f, controller="mfpc-l1")
    assert (mine.mfpc.q_along, mine.ppd.eta) == (10.0, 0.5)
    assert mine.mfpc.q_cross == tuned.mfpc.q_cross  # what the file leaves stays tuned
    f.write_text("[mfpc]\nq_along = 10\n[mfpc_l1.mfpc]\nq_along = 12\n")
    assert load_gains(f, controller="mfpc-l1").mfpc.q_along == 12.0  # its own over plain
    assert load_gains(f, controller="mfpc-pd", flight=("mfpc-pd", "mfpc-l1")).mfpc.q_along == 10
    line = load_gains(f, controller="mfpc-l1", overrides={"mfpc_l1": {"mfpc": {"q_along": 3}}})
    assert line.mfpc.q_along == 3.0


# ---------------------------------------------------------------- through fw-reproduce

def _reproduce(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fwuav_tools.reproduce", "--scenario", "circle",
                           "--duration", "30", *args], capture_output=True, text=True,
                          timeout=300, check=False)


def _rmse(out: str, controller: str) -> float:
    row = next(line for line in out.splitlines() if line.startswith(controller + " "))
    return float(row.split()[1])


def test_a_gains_file_changes_mfpc_l1s_flight_and_the_command_line_wins(tmp_path) -> None:
    f = tmp_path / "q.toml"
    f.write_text("[mfpc]\nq_along = 10\n")
    tuned = load_gains(controller="mfpc-l1").mfpc.q_along
    runs = [_reproduce("--controllers", "mfpc-l1", *extra) for extra in (
        (), ("--gains", str(f)), ("--gains", str(f), "--gain", f"mfpc.q_along={tuned!r}"))]
    for r in runs:
        assert r.returncode == 0, r.stderr
    base, with_file, overridden = (_rmse(r.stdout, "mfpc-l1") for r in runs)
    assert with_file != base
    assert overridden == base


@pytest.mark.parametrize(("controller", "text", "needle"), [
    ("pid", "[pid]\ncourse_offset_max_rad = 5.0", "pid.course_offset_max_rad"),
    ("mfac", "[ppd]\neta = 3.0", "ppd.eta"),
    ("mfpc-pd", "[mfpc]\nhorizon = 99", "mfpc.horizon"),
    ("mfpc-l1", "[ppd]\neta = 3.0", "ppd.eta"),
    ("mpc", "[mpc]\nhorizon = 0", "mpc.horizon"),
])
def test_unknown_keys_and_out_of_range_values_are_refused_by_name(tmp_path, controller, text,
                                                                  needle) -> None:
    for body, name in ((text, needle), ("[limits]\ndt_max_s_typo = 1.0", "limits.dt_max_s_typo"),
                       ("[mpc_l1]\nl1_m = 1.0", "[mpc_l1]")):
        f = tmp_path / "bad.toml"
        f.write_text(body)
        r = _reproduce("--controllers", controller, "--gains", str(f))
        assert r.returncode == 2, (controller, body, r.stdout)
        assert name in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_table_no_controller_of_the_flight_reads_is_refused(tmp_path) -> None:
    f = tmp_path / "pid.toml"
    f.write_text("[pid]\nalong_kp = 1.0\n")
    r = _reproduce("--controllers", "mfpc-l1,mpc", "--gains", str(f))
    assert r.returncode == 2 and "[pid] (along_kp)" in r.stderr, r.stderr
    r = _reproduce("--controllers", "mfpc-l1", "--gain", "mfpc_pd.kp=[[1, 0], [0, 1]]")
    assert r.returncode == 2 and "[mfpc_pd] (kp)" in r.stderr, r.stderr
