"""Plots of fw-reproduce runs: north-east tracks (as the paper's Fig. 5-7) and error.

matplotlib is an optional extra (`pip install .[plot]`); importing this module without
it raises ImportError, which fw-reproduce turns into a clear message.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from companion.trajectories import Trajectory


def plot_scenario(out_dir: pathlib.Path, scenario: str, runs: Sequence[Any],
                  trajectory: Trajectory) -> list[pathlib.Path]:
    """Write <scenario>_track.png and <scenario>_error.png; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    duration = max((r.samples[-1].time_s for r in runs if r.samples), default=160.0)
    refs = [trajectory.reference(0.1 * k) for k in range(int(duration * 10) + 1)]
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot([p.east_m for p in refs], [p.north_m for p in refs], "k--", lw=1.5,
            label="reference")
    for r in runs:
        ax.plot([s.east_m for s in r.samples], [s.north_m for s in r.samples], lw=1,
                label=r.controller)
    ax.set_xlabel("East (m)")
    ax.set_ylabel("North (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{scenario}: north-east track")
    ax.legend()
    track = out_dir / f"{scenario}_track.png"
    fig.savefig(track, dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in runs:
        ax.semilogy([s.time_s for s in r.samples], [max(s.error_m, 1e-4) for s in r.samples],
                    lw=1, label=r.controller)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to reference (m)")
    ax.set_title(f"{scenario}: tracking error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    error = out_dir / f"{scenario}_error.png"
    fig.savefig(error, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [track, error]
