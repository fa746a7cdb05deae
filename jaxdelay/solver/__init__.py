"""Fixed-step, differentiable delay-differential-equation solver."""

from .history import ConstantHistory, RingHistory, hermite
from .rk4 import RK4
from .ros2 import ROS2
from .solution import RESULTS, Solution, SolverFailedError
from .solve_dde import METHODS, solve_dde
from .stepper import AbstractStepper

__all__ = [
    "AbstractStepper",
    "ConstantHistory",
    "METHODS",
    "RESULTS",
    "RK4",
    "ROS2",
    "RingHistory",
    "Solution",
    "SolverFailedError",
    "hermite",
    "solve_dde",
]
