"""jaxdelay: differentiable models, delayed closed loops and stability for robot manipulators."""

from jaxdelay import model, stability
from jaxdelay.model import DCMotors, OpenChain, Plant, paper_plant

__all__ = ["DCMotors", "OpenChain", "Plant", "model", "paper_plant", "stability"]
__version__ = "0.1.0"
