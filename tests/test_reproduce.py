"""fw-reproduce as a real subprocess: table, JSON shape, plots, bad input."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.cli_support import run_module

KEYS = {"rmse_m", "rmse_settled_m", "xtrack_rmse_m", "max_err_m", "compute_us_median",
        "compute_us_p99", "wall_s", "sim_s", "steps", "diverged"}


def _reproduce(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("fwuav_tools.reproduce", *args, timeout_s=600.0)


def test_json_shape_and_table(tmp_path) -> None:
    out = tmp_path / "r.json"
    r = _reproduce("--scenario", "circle", "--controllers", "pid,mfpc-l1", "--duration", "30",
                   "--json", str(out), "--plot", str(tmp_path / "plots"))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())["scenarios"]["circle"]
    assert set(data) == {"pid", "mfpc-l1"}
    for row in data.values():
        assert set(row) == KEYS
        assert row["steps"] == 3000 and row["sim_s"] == pytest.approx(30.0, abs=0.02)
        assert not row["diverged"] and row["rmse_m"] < 5.0
    assert "mfpc-l1" in r.stdout and "paper" in r.stdout
    assert (tmp_path / "plots" / "circle_track.png").stat().st_size > 10_000


def test_trajectory_file_is_named_by_its_stem(tmp_path) -> None:
    f = tmp_path / "square.toml"
    f.write_text('kind = "waypoints"\nspeed = 25.0\naltitude = 120.0\nturn_radius = 150.0\n'
                 'loop = true\npoints = [[0, 0], [600, 0], [600, 600], [0, 600]]\n')
    out = tmp_path / "r.json"
    r = _reproduce("--trajectory", str(f), "--controllers", "mfpc-l1", "--duration", "20",
                   "--json", str(out))
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())["scenarios"]
    assert list(rows) == ["square"]
    # the loop's first point is a corner: the path is anchored at the vehicle, as over
    # MAVLink, so the reference starts where it is (not 150 m ahead, past the arc)
    assert rows["square"]["mfpc-l1"]["max_err_m"] < 5.0, rows


@pytest.mark.parametrize(("args", "needle"), [
    (["--controllers", "pid,lqr"], "lqr"),
    (["--wind", "steady:x"], "steady:x"),
    (["--duration", "0"], "--duration"),
    (["--trajectory", "/nonexistent.toml"], "nonexistent"),
    (["--gps-noise", "0.3,x"], "--gps-noise"),
])
def test_bad_input_exits_2(args: list[str], needle: str) -> None:
    r = _reproduce(*args)
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_markdown_tables_are_read_back_and_checked(tmp_path) -> None:
    """The README's tables: written by --markdown, read back by the check, and a changed
    published figure is named with both values."""
    out, md = tmp_path / "r.json", tmp_path / "tables.md"
    r = _reproduce("--scenario", "circle", "--controllers", "pid,mfpc-l1", "--duration", "20",
                   "--json", str(out), "--markdown", str(md), "--check-readme", str(md))
    assert r.returncode == 2 and "cannot read" in r.stderr  # checked before flying
    r = _reproduce("--scenario", "circle", "--controllers", "pid,mfpc-l1", "--duration", "20",
                   "--json", str(out), "--markdown", str(md))
    assert r.returncode == 0, r.stderr
    row = json.loads(out.read_text())["scenarios"]["circle"]["mfpc-l1"]
    text = md.read_text()
    assert f"| mfpc-l1 | 0.0855 | {row['rmse_m']:.4f} | {row['rmse_m'] / 0.0855:.2f} |" in text
    readme = tmp_path / "README.md"
    readme.write_text("# results\n\n" + text.replace("**circle**", "**circle** (eq 26)"))
    r = _reproduce("--scenario", "circle", "--controllers", "pid,mfpc-l1", "--duration", "20",
                   "--check-readme", str(readme))
    assert r.returncode == 0, r.stderr
    assert "every published figure" in r.stdout
    wrong = f"{row['max_err_m'] + 0.5:.2f}"
    readme.write_text(text.replace(f" {row['max_err_m']:.2f} |", f" {wrong} |"))
    r = _reproduce("--scenario", "circle", "--controllers", "pid,mfpc-l1", "--duration", "20",
                   "--check-readme", str(readme))
    assert r.returncode == 1
    assert (f"circle / mfpc-l1 / max m: published {wrong}, flown {row['max_err_m']:.2f}"
            in r.stderr), r.stderr


def test_check_names_missing_tables_and_rows() -> None:
    from fwuav_tools.published import check_published, markdown_tables

    rows = {"pid": {"rmse_m": 1.0, "rmse_settled_m": 0.5, "xtrack_rmse_m": 0.2,
                    "max_err_m": 3.0, "compute_us_median": 5.0, "compute_us_p99": 9.0,
                    "diverged": False}}
    text = markdown_tables({"circle": rows}, {"circle": {"pid": 2.0}})
    assert "| pid | 2.0000 | 1.0000 | 0.50 | 0.5000 | 0.2000 | 3.00 | 5 / 9 |" in text
    assert check_published(text, {"circle": rows}, {"circle": {"pid": 2.0}}) == []
    more = {"circle": {**rows, "mpc": rows["pid"]}, "s-curve": rows}
    assert check_published(text, more, {}) == [
        "circle / pid / ours/paper: published 0.50, flown -",
        "circle / mpc: no published row", "s-curve: no published table"]


def test_with_gps_noise_the_true_track_is_scored() -> None:
    """The controller sees the noisy reports; the score is the true position's. With
    0.3 m of white noise on each reported position the reported error could not fall
    below ~0.42 m (0.3 m in each of two axes), while MFPC-L1's true error after 20 s on
    the circle stays a few centimetres; the same seed gives the same flight."""
    from companion.trajectories import load_trajectory
    from fwuav_tools.reproduce import fly
    from sim_vehicle.sensors import SensorSpec

    noisy = SensorSpec(0.3, 0.1, 0.0)
    runs = [fly("mfpc-l1", load_trajectory("circle"), "none", 60.0, seed=1,
                sensors=noisy).result for _ in range(2)]
    scores = [(r.rmse_m, r.rmse_settled_m, r.xtrack_rmse_m, r.max_err_m) for r in runs]
    assert scores[0] == scores[1]
    assert runs[0].rmse_settled_m < 0.1, runs[0]
    ideal = fly("mfpc-l1", load_trajectory("circle"), "none", 60.0).result
    assert runs[0].rmse_settled_m != ideal.rmse_settled_m  # the noise reached the law
