"""jaxdelay: differentiable models, delayed closed loops and stability for robot manipulators."""

from jaxdelay import model, solver, stability
from jaxdelay.model import DCMotors, OpenChain, Plant, paper_plant
from jaxdelay.solver import RESULTS, Solution, SolverFailedError, solve_dde

__all__ = [
    "DCMotors",
    "OpenChain",
    "Plant",
    "RESULTS",
    "Solution",
    "SolverFailedError",
    "model",
    "paper_plant",
    "solve_dde",
    "solver",
    "stability",
]
__version__ = "0.1.0"
