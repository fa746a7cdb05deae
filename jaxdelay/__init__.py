"""jaxdelay: differentiable models, delayed closed loops and stability for robot manipulators."""

from jaxdelay import control, design, loop, model, optimize, paper, reference, solver, stability
from jaxdelay.loop.closed_loop import ClosedLoop, Simulation, simulate
from jaxdelay.loop.linearization import Linearization, linearize
from jaxdelay.model import DCMotors, OpenChain, Plant
from jaxdelay.paper import paper_plant
from jaxdelay.solver import (
    RESULTS,
    AbstractDelay,
    ConstantDelay,
    PiecewiseConstantDelay,
    SampleAndHold,
    SmoothDelay,
    Solution,
    SolverFailedError,
    solve_dde,
)

__all__ = [
    "AbstractDelay",
    "ClosedLoop",
    "ConstantDelay",
    "DCMotors",
    "Linearization",
    "OpenChain",
    "PiecewiseConstantDelay",
    "Plant",
    "RESULTS",
    "SampleAndHold",
    "Simulation",
    "SmoothDelay",
    "Solution",
    "SolverFailedError",
    "control",
    "design",
    "loop",
    "linearize",
    "model",
    "optimize",
    "paper",
    "paper_plant",
    "reference",
    "simulate",
    "solve_dde",
    "solver",
    "stability",
]
__version__ = "0.1.0"
