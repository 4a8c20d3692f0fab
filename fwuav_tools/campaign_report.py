"""What a campaign's flights say: per-controller statistics, a markdown table, an ECDF plot.

Statistics per controller row over its flights: median, p90, p99 and worst of the RMSE
after 20 s and of the whole-run RMSE (nearest-rank percentiles; a diverged flight
counts as an infinite error, so it ranks worst and a percentile it reaches is "inf",
JSON null), the divergence rate (error > 500 m or non-finite), and the share of cases
(draw x trajectory x wind) where the row is best, i.e. has the lowest RMSE after 20 s
among the campaign's controllers (ties split). The re-identified MPC ("mpc-reid") is
not one of them: its best_share is the share of cases where it would be best with it in
place of the frozen-model MPC.
"""

from __future__ import annotations

import math
import pathlib
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from fwuav_tools.campaign_spec import REIDENTIFIED

QUANTILES = (("median", 0.5), ("p90", 0.9), ("p99", 0.99))
METRICS = ("rmse_settled_m", "rmse_m")


def _error(flight: dict[str, Any], metric: str) -> float:
    value = flight[metric]
    return math.inf if flight["diverged"] or value is None else float(value)


def _nearest_rank(ordered: Sequence[float], q: float) -> float:
    return ordered[max(0, math.ceil(q * len(ordered)) - 1)]


def distribution(values: Iterable[float]) -> dict[str, float | None]:
    """median, p90, p99, worst (nearest rank); inf as None (JSON null)."""
    ordered = sorted(values)
    out: dict[str, float | None] = {}
    for name, q in (*QUANTILES, ("worst", 1.0)):
        v = _nearest_rank(ordered, q) if ordered else math.nan
        out[name] = v if math.isfinite(v) else None
    return out


def best_shares(flights: Sequence[dict[str, Any]], rows: Sequence[str]) -> dict[str, float]:
    """Per row: the share of cases where it has the lowest RMSE after 20 s (see above)."""
    cases: dict[tuple[Any, ...], dict[str, float]] = defaultdict(dict)
    for f in flights:
        cases[(f["draw"], f["trajectory"], f["wind"])][f["controller"]] = _error(
            f, "rmse_settled_m")
    wins = dict.fromkeys(rows, 0.0)
    frozen = [r for r in rows if r != REIDENTIFIED]
    for errors in cases.values():
        _credit(wins, {r: errors[r] for r in frozen if r in errors})
        if REIDENTIFIED in errors and "mpc" in errors:
            swapped = {r: errors[r] for r in frozen if r in errors and r != "mpc"}
            swapped[REIDENTIFIED] = errors[REIDENTIFIED]
            mine = dict.fromkeys(swapped, 0.0)
            _credit(mine, swapped)
            wins[REIDENTIFIED] += mine[REIDENTIFIED]
    n = len(cases)
    return {r: (wins[r] / n if n else math.nan) for r in rows}


def _credit(wins: dict[str, float], errors: dict[str, float]) -> None:
    if not errors:
        return
    low = min(errors.values())
    if not math.isfinite(low):
        return  # every row diverged: nobody is best
    best = [r for r, e in errors.items() if e == low]
    for r in best:
        wins[r] += 1.0 / len(best)


def summarize(flights: Sequence[dict[str, Any]], rows: Sequence[str]) -> dict[str, Any]:
    """The JSON summary, keyed by controller row."""
    shares = best_shares(flights, rows)
    out: dict[str, Any] = {}
    for row in rows:
        mine = [f for f in flights if f["controller"] == row]
        diverged = sum(f["diverged"] for f in mine)
        out[row] = {
            **{m: distribution(_error(f, m) for f in mine) for m in METRICS},
            "flights": len(mine),
            "diverged": diverged,
            "divergence_rate": diverged / len(mine) if mine else math.nan,
            "best_share": shares[row],
        }
    return out


def by_scenario(flights: Sequence[dict[str, Any]], rows: Sequence[str]) -> dict[str, Any]:
    """summarize() per "trajectory/wind"."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for f in flights:
        groups[scenario_name(f["trajectory"], f["wind"])].append(f)
    return {name: summarize(group, rows) for name, group in groups.items()}


def scenario_name(trajectory: str, wind: str) -> str:
    return trajectory if wind == "none" else f"{trajectory} / {wind}"


def _cell(v: float | None) -> str:
    return "inf" if v is None else f"{v:.3f}"


def markdown_table(summary: dict[str, Any], title: str) -> str:
    """One table: a row per controller, RMSE after 20 s and whole-run, failures, wins."""
    lines = [f"**{title}**", "",
             "| controller | >20 s median m | p90 | p99 | worst | whole-run median m | p90 "
             "| p99 | worst | diverged | best share |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row, s in summary.items():
        a, b = s["rmse_settled_m"], s["rmse_m"]
        cells = [_cell(a[k]) for k in ("median", "p90", "p99", "worst")]
        cells += [_cell(b[k]) for k in ("median", "p90", "p99", "worst")]
        lines.append(f"| {row} | " + " | ".join(cells)
                     + f" | {s['diverged']}/{s['flights']} ({100 * s['divergence_rate']:.1f} %)"
                     + f" | {100 * s['best_share']:.1f} % |")
    return "\n".join(lines) + "\n"


def plot_ecdf(directory: pathlib.Path, flights: Sequence[dict[str, Any]],
              rows: Sequence[str], title: str) -> pathlib.Path:
    """campaign_ecdf.png: per scenario, the ECDF of each row's RMSE after 20 s and over
    the whole run (a diverged flight never arrives: the curve tops out below 1)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({scenario_name(f["trajectory"], f["wind"]) for f in flights})
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 3.6 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        here = [f for f in flights if scenario_name(f["trajectory"], f["wind"]) == name]
        for j, (metric, label) in enumerate((("rmse_settled_m", "RMSE after 20 s (m)"),
                                             ("rmse_m", "whole-run RMSE (m)"))):
            ax = axes[i][j]
            for row in rows:
                errs = sorted(_error(f, metric) for f in here if f["controller"] == row)
                finite = [e for e in errs if math.isfinite(e)]
                if not errs or not finite:
                    continue
                ys = [(k + 1) / len(errs) for k in range(len(finite))]
                ax.step(finite, ys, where="post", label=row,
                        linestyle="--" if row == REIDENTIFIED else "-")
            ax.set_xscale("log")
            ax.set_ylim(0.0, 1.02)
            ax.set_xlabel(label)
            ax.set_ylabel("share of draws")
            ax.set_title(name)
            ax.grid(True, which="both", alpha=0.3)
        axes[i][0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    directory.mkdir(parents=True, exist_ok=True)
    out = directory / "campaign_ecdf.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
