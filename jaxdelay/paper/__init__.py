"""The paper (Buzurovic et al.): every printed number (:mod:`jaxdelay.paper.printed`), its robot
(:mod:`jaxdelay.paper.robot`), its reference trajectories, and the sections of the reproduction
report, which compute and compare but never render (the app writes files and figures)."""

from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.printed_matrices import paper_matrices, paper_theorem1_check
from jaxdelay.paper.robot import cylinder_inertia, paper_chain, paper_motors, paper_plant

__all__ = [
    "PAPER_Q0",
    "cylinder_inertia",
    "paper_chain",
    "paper_matrices",
    "paper_motors",
    "paper_plant",
    "paper_theorem1_check",
]
