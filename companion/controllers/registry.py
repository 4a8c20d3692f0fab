"""The one list of trajectory controllers: names, classes, the gains each reads.

Pure data, importing nothing of the laws (they import base.py, which imports nothing of
them either): `make_controller` imports a law's module the first time it is asked for.
Every tool takes the names, the order and the gains sections from here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """One controller: its registry name, where its class is, the gains it reads."""

    name: str
    target: str
    """module:Class of the law."""
    section: str
    """Its own gains section (tuned values of shared sections in [section.shared])."""
    reads: tuple[str, ...]
    """Every gains section it reads."""
    rate_section: str
    """The section whose sample_period_s sets its sampling (fw-companion --rate)."""


CONTROLLERS: tuple[ControllerSpec, ...] = (
    ControllerSpec("pid", "companion.controllers.pid:PidController", "pid",
                   ("limits", "pid"), "pid"),
    ControllerSpec("mfac", "companion.controllers.mfac:MfacController", "mfac",
                   ("limits", "ppd", "mfac"), "mfac"),
    ControllerSpec("mfpc-pd", "companion.controllers.mfpc_pd:MfpcPdController", "mfpc_pd",
                   ("limits", "ppd", "mfpc", "mfpc_pd"), "mfpc"),
    ControllerSpec("mfpc-l1", "companion.controllers.mfpc_l1:MfpcL1Controller", "mfpc_l1",
                   ("limits", "ppd", "mfpc", "mfpc_l1"), "mfpc"),
    ControllerSpec("mpc", "companion.controllers.mpc:MpcController", "mpc",
                   ("limits", "mpc"), "mpc"),
)
"""The paper's four laws and the model-based baseline, in the paper's order."""

SPECS = {c.name: c for c in CONTROLLERS}
NAMES = tuple(SPECS)
CONTROLLER_SECTIONS = {c.name: c.section for c in CONTROLLERS}
CONTROLLER_READS = {c.name: c.reads for c in CONTROLLERS}
RATE_SECTIONS = {c.name: c.rate_section for c in CONTROLLERS}
