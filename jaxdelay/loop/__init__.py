"""The delayed closed loop (plant + controller + reference, eqs. 9-10) and its linearisation
(eqs. 12-13, 21)."""

from jaxdelay.loop.closed_loop import ClosedLoop, Simulation, simulate
from jaxdelay.loop.linearization import Linearization, equilibrium, linearize

__all__ = ["ClosedLoop", "Linearization", "Simulation", "equilibrium", "linearize", "simulate"]
