"""tools.robustness: the seeded-turbulence study, run as a subprocess."""

from __future__ import annotations

import json
import subprocess

from tests.cli_support import run_module


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("tools.robustness", *args)


def test_a_short_study_prints_and_writes_every_controller(tmp_path) -> None:
    out = tmp_path / "r.json"
    r = _run("--seeds", "2", "--duration", "10", "--controllers", "pid,mfpc-l1",
             "--json", str(out))
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())["controllers"]
    assert list(rows) == ["pid", "mfpc-l1"] and "mfpc-l1" in r.stdout
    for row in rows.values():
        assert row["seeds"] == 2 and row["diverged"] == 0
        # two seeds are two gust histories: the worst lies above the mean
        assert row["rmse_m_worst"] > row["rmse_m_mean"] > 0.0
        assert row["rmse_m_mean"] < 10.0


def test_bad_options_are_refused_in_one_line() -> None:
    for args, needle in ((["--seeds", "0"], "--seeds"), (["--controllers", "lqr"], "lqr")):
        r = _run(*args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
