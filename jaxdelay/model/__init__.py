"""Manipulator and actuator models: eqs. (4)-(11) of the paper.

The paper's own robot (Tables 1-2) is :func:`jaxdelay.paper.paper_plant`."""

from jaxdelay.model import lagrangian
from jaxdelay.model.actuator import DCMotors, actuator_matrices
from jaxdelay.model.chain import Kinematics, OpenChain, rotation
from jaxdelay.model.plant import Plant, join_state, split_state
from jaxdelay.model.urdf import JointLimits, UrdfChain, load_urdf

__all__ = [
    "DCMotors",
    "JointLimits",
    "Kinematics",
    "OpenChain",
    "Plant",
    "UrdfChain",
    "actuator_matrices",
    "join_state",
    "lagrangian",
    "load_urdf",
    "rotation",
    "split_state",
]
