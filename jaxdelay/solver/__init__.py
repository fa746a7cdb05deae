"""Fixed-step, differentiable delay-differential-equation solver."""

from .delays import (
    AbstractDelay,
    ConstantDelay,
    PiecewiseConstantDelay,
    SampleAndHold,
    SmoothDelay,
)
from .history import ConstantHistory, RingHistory, hermite
from .rk4 import RK4
from .ros2 import ROS2
from .solution import RESULTS, Solution, SolverFailedError
from .solve_dde import METHODS, solve_dde
from .stepper import AbstractStepper

__all__ = [
    "AbstractDelay",
    "AbstractStepper",
    "ConstantDelay",
    "ConstantHistory",
    "METHODS",
    "PiecewiseConstantDelay",
    "RESULTS",
    "RK4",
    "ROS2",
    "RingHistory",
    "SampleAndHold",
    "SmoothDelay",
    "Solution",
    "SolverFailedError",
    "hermite",
    "solve_dde",
]
