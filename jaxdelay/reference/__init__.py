"""Joint-space references for the closed loop (steps, sinusoids, Cartesian paths via IK)."""

from jaxdelay.reference.base import AbstractReference
from jaxdelay.reference.cartesian import LoopPath, TabulatedReference, inverse_kinematics
from jaxdelay.reference.joint import JointSinusoid, JointStep

__all__ = [
    "AbstractReference",
    "JointSinusoid",
    "JointStep",
    "LoopPath",
    "TabulatedReference",
    "inverse_kinematics",
]
