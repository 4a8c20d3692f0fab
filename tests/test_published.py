"""Golden results: the README's tables are what fw-reproduce flies today.

A real subprocess of the CLI flies the paper's three scenarios (15 flights, ~30 s) and
every flown figure of README.md's tables must match within 1 % (and the printed
rounding), so a change that moves a published number cannot land without the README
saying so. The tolerance leaves room for a new numpy or OSQP build's last digits; the
exact check is `make check-readme`.
"""

from __future__ import annotations

import json
import math
import pathlib

import pytest

from tests.cli_support import run_module
from tools.published import CHECKED, published_tables

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
PRINTED_STEP = {"{:.4f}": 1e-4, "{:.2f}": 1e-2}


def test_readme_tables_are_what_fw_reproduce_flies(tmp_path) -> None:
    out = tmp_path / "r.json"
    r = run_module("tools.reproduce", "--scenario", "all", "--json", str(out),
                   timeout_s=900.0)
    assert r.returncode == 0, r.stderr
    flown = json.loads(out.read_text())["scenarios"]
    published = published_tables(README.read_text(encoding="utf-8"))
    assert set(published) >= set(flown), sorted(published)
    compared = 0
    for scenario, rows in flown.items():
        for controller, row in rows.items():
            cells = published[scenario][controller]
            for column, key, fmt in CHECKED:
                if key == "ratio":
                    continue
                value = float(cells[column].split()[0])
                assert math.isfinite(row[key]), (scenario, controller, key)
                assert row[key] == pytest.approx(value, rel=0.01, abs=PRINTED_STEP[fmt]), (
                    f"{scenario} / {controller} / {column}: README {value}, flown {row[key]}")
                compared += 1
    assert compared == 3 * 5 * 4
