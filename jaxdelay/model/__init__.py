"""Manipulator and actuator models: eqs. (4)-(11) of the paper."""

from jaxdelay.model import lagrangian
from jaxdelay.model.actuator import DCMotors, actuator_matrices
from jaxdelay.model.chain import Kinematics, OpenChain, rotation
from jaxdelay.model.plant import Plant, join_state, split_state
from jaxdelay.model.presets import PAPER_Q0, paper_chain, paper_motors, paper_plant
from jaxdelay.model.urdf import JointLimits, UrdfChain, load_urdf

__all__ = [
    "DCMotors",
    "JointLimits",
    "Kinematics",
    "OpenChain",
    "PAPER_Q0",
    "Plant",
    "UrdfChain",
    "actuator_matrices",
    "join_state",
    "lagrangian",
    "load_urdf",
    "paper_chain",
    "paper_motors",
    "paper_plant",
    "rotation",
    "split_state",
]
