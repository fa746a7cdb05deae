"""Small plants shared by the tests."""

from jaxdelay.model import DCMotors, OpenChain, Plant
from jaxdelay.paper import paper_motors


def slide(gravity=(0, 0, 0)) -> Plant:
    """One prismatic joint (0.5 kg, 0.1 m link along x) driven by the paper's first motor."""
    chain = OpenChain(
        "P",
        axes=[[1, 0, 0]],
        link_vectors=[[0.1, 0, 0]],
        com=[[0.05, 0, 0]],
        masses=[0.5],
        gravity=gravity,
    )
    m = paper_motors()
    motor = DCMotors(**{k: getattr(m, k)[:1] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
    return Plant(chain, motor)
