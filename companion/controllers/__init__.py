"""Trajectory controllers: PID, MFAC, MFPC-PD, MFPC-L1 (the paper's) and a model-based MPC.

    from companion.controllers import make_controller
    ctl = make_controller("mfpc-l1")          # gains from config/gains.toml
    ctl.reset(state, trajectory.reference(state.time_s))
    cmd = ctl.step(state, trajectory.reference(state.time_s))   # -> GuidanceCommand
"""

from companion.controllers.base import Controller, controller_names, make_controller
from companion.controllers.gains import Gains, load_gains

__all__ = ["Controller", "Gains", "controller_names", "load_gains", "make_controller"]
