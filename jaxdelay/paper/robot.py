"""The paper's 5-DOF robot (Tables 1 and 2) as a preset, with every reading of the tables stated.

Joints: P, P, R, P, R. The paper's Fig. 5 gives joints 1, 2, 4 in mm and joints 3, 5 as angles,
which fixes the types; the axes ``e_i`` of Table 1 are used as printed.

Reading of Table 1 (the paper does not define rho_ii and rho_i):

* ``rho_i`` is the vector from joint i to the centre of mass of link i;
* ``rho_ii`` is the vector from joint i+1 back to joint i, so link i's vector (joint i -> joint
  i+1) is ``-rho_ii``.

With this reading every centre of mass lies on its link segment, at its midpoint for links 1, 2
and 5 (|rho_i| = |rho_ii| / 2 there); the alternative reading (rho_ii = joint -> centre of mass,
rho_i = centre of mass -> next joint) would put link 1's centre of mass 0.2 m beyond a 0.1 m link.

Table 1 gives no inertia tensors, and with point masses the last revolute joint (axis along its
own link) would have zero inertia. Each link is therefore a uniform solid cylinder of radius
``link_radius`` (default 1 cm) about its link vector, inertia taken about the centre of mass;
``link_radius=0`` gives point masses.

Gravity is -9.81 m/s^2 along z of the base frame (Fig. 1's vertical axis). Friction F is not in
Table 2 and defaults to 0. Units are SI: the paper's initial condition q0 = (0, -17, 0, 1, 0) in
mm / rad is ``PAPER_Q0`` (:mod:`jaxdelay.paper.printed`) in m / rad.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdelay.model.actuator import DCMotors
from jaxdelay.model.chain import OpenChain
from jaxdelay.model.plant import Plant
from jaxdelay.paper.printed import PAPER_JOINT_TYPES, TABLE1, TABLE2


def cylinder_inertia(mass: float, axis_vector, radius: float) -> np.ndarray:
    """Inertia tensor [kg m^2] about the centre of mass of a uniform solid cylinder.

    Args:
        mass: [kg]. axis_vector: ``(3,)`` the cylinder's axis, its length the cylinder's length [m].
        radius: [m], >= 0.
    """
    v = np.asarray(axis_vector, dtype=float)
    length = float(np.linalg.norm(v))
    e = v / length if length > 0 else np.array([0.0, 0.0, 1.0])
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    return transverse * np.eye(3) + (axial - transverse) * np.outer(e, e)


def paper_chain(link_radius: float = 0.01, gravity=(0.0, 0.0, -9.81)) -> OpenChain:
    """The paper's open chain (Table 1), read as the module docstring states."""
    if not np.isfinite(link_radius) or link_radius < 0:
        raise ValueError(f"link_radius must be a finite length >= 0 [m]; got {link_radius}")
    link_vectors = -np.asarray(TABLE1["rho_ii"], dtype=float)
    inertias = np.stack(
        [cylinder_inertia(m, lv, link_radius) for m, lv in zip(TABLE1["m"], link_vectors)]
    )
    return OpenChain(
        joint_types=PAPER_JOINT_TYPES,
        axes=TABLE1["e"],
        link_vectors=link_vectors,
        com=TABLE1["rho_i"],
        masses=TABLE1["m"],
        inertias=inertias,
        gravity=gravity,
    )


def paper_motors(friction=None, **overrides) -> DCMotors:
    """The paper's actuators (Table 2); ``overrides`` replace whole rows, e.g. ``N_v=(...)``."""
    rows = {k: jnp.asarray(v, dtype=float) for k, v in TABLE2.items()}
    unknown = set(overrides) - set(rows)
    if unknown:
        raise ValueError(
            f"paper_motors: unknown Table 2 row(s) {sorted(unknown)}; allowed: {sorted(rows)}"
        )
    rows.update({k: jnp.asarray(v, dtype=float) for k, v in overrides.items()})
    return DCMotors(**rows, F=friction)


def paper_plant(
    link_radius: float = 0.01, friction=None, transfer=None, gravity=(0.0, 0.0, -9.81)
) -> Plant:
    """The paper's coupled robot-plus-actuator plant, eq. (10), from Tables 1 and 2."""
    return Plant(paper_chain(link_radius, gravity), paper_motors(friction), transfer)
