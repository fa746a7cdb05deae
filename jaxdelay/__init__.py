"""jaxdelay: differentiable models, delayed closed loops and stability for robot manipulators."""

# jaxdelay.linearization is the module, jd.linearize its function (a module named like the
# function would be shadowed by it)
from jaxdelay import control, linearization, model, reference, solver, stability
from jaxdelay.closed_loop import ClosedLoop, Simulation, simulate
from jaxdelay.linearization import Linearization, linearize
from jaxdelay.model import DCMotors, OpenChain, Plant, paper_plant
from jaxdelay.solver import RESULTS, Solution, SolverFailedError, solve_dde

__all__ = [
    "ClosedLoop",
    "DCMotors",
    "Linearization",
    "OpenChain",
    "Plant",
    "RESULTS",
    "Simulation",
    "Solution",
    "SolverFailedError",
    "control",
    "linearization",
    "linearize",
    "model",
    "paper_plant",
    "reference",
    "simulate",
    "solve_dde",
    "solver",
    "stability",
]
__version__ = "0.1.0"
