"""Trajectory controllers: PID, MFAC, MFPC-PD, MFPC-L1 (the paper's) and a model-based MPC.

    from companion.controllers import make_controller
    ctl = make_controller("mfpc-l1")          # gains from companion/config/gains.toml
    ctl.reset(state, trajectory.reference(state.time_s, ctl.preview_s))
    cmd = ctl.step(state, trajectory.reference(state.time_s, ctl.preview_s))  # -> GuidanceCommand

`ctl.preview_s` are the times ahead at which the law reads the path (empty unless its
gains ask for a preview); companion.flight_loop.FlightLoop does all this and scores it.
"""

from companion.controllers.base import Controller, controller_names, make_controller
from companion.controllers.gains import Gains, load_gains

__all__ = ["Controller", "Gains", "controller_names", "load_gains", "make_controller"]
