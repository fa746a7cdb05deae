"""Report section: the open chain of Table 1 as read by the preset (no printed counterpart)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxdelay.document import Section, Table
from jaxdelay.model.plant import Plant


def model_section(plant: Plant, q0) -> Section:
    """Forward kinematics, H(q0) and h(q0, 0) of the preset chain, for the reader to check."""
    chain = plant.chain
    q0 = jnp.asarray(q0, dtype=float)
    kin, H, h = _evaluate(chain, q0)
    H, h = np.asarray(H), np.asarray(h)
    n = chain.n
    return Section(
        key="model",
        title="Model: the open chain of Table 1",
        text=(
            "Joints P, P, R, P, R (Fig. 5's units); rho_i read as joint i -> centre of mass of "
            "link i, rho_ii as joint i+1 -> joint i (link vector -rho_ii); links as uniform "
            "cylinders of radius 1 cm (Table 1 gives no inertias); gravity -9.81 m/s^2 along z. "
            "H and h are derived by autodiff of the Lagrangian. The paper prints none of these "
            "numbers, so they are shown for inspection, not compared."
        ),
        tables=[
            Table(
                "Joint origins and centres of mass at q0 [m]",
                ["joint", "type", "origin", "centre of mass"],
                [
                    [i + 1, chain.joint_types[i], _vec(kin.joint_origins[i]), _vec(kin.com[i])]
                    for i in range(n)
                ]
                + [["end effector", "", _vec(kin.end_effector), ""]],
            ),
            Table(
                "H(q0) (eq. 8) and h(q0, 0) (gravity only)",
                ["row", *[f"H[:, {j + 1}]" for j in range(n)], "h"],
                [[i + 1, *(float(H[i, j]) for j in range(n)), float(h[i])] for i in range(n)],
            ),
        ],
    )


def _vec(v) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in v) + ")"


@eqx.filter_jit
def _evaluate(chain, q0):
    return (
        chain.forward_kinematics(q0),
        chain.inertia_matrix(q0),
        chain.bias_forces(q0, jnp.zeros_like(q0)),
    )
