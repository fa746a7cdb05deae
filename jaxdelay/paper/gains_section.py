"""Report section: Table 4 (gains, eq. 19) against the formula as printed and as derived."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdelay.control.gains import (
    decoupled_joint_poles,
    eq19_gains_printed,
    kv_critical,
    omega0_from_kp,
)
from jaxdelay.document import Row, Section, Table
from jaxdelay.model.plant import Plant
from jaxdelay.paper.printed import TABLE4


def gains_section(plant: Plant, q_design) -> Section:
    """Invert eq. (19)'s Kp for omega0, recompute Kv both ways, and compare with Table 4.

    Args:
        plant: the robot plus actuators.
        q_design: ``(n,)`` configuration at which H_ii is taken (the paper's q0).
    """
    motors = plant.motors
    q_design = jnp.asarray(q_design, dtype=float)
    H_diag = jnp.diag(plant.chain.inertia_matrix(q_design))
    Kp = jnp.asarray(TABLE4["Kp"], dtype=float)
    Kv_printed = jnp.asarray(TABLE4["Kv"], dtype=float)
    w_full = omega0_from_kp(Kp, H_diag, motors)
    w_motor = omega0_from_kp(Kp, jnp.zeros_like(H_diag), motors)
    _, kv_as_printed = eq19_gains_printed(H_diag, motors, w_full)
    kv_crit = kv_critical(Kp, H_diag, motors)
    n = plant.n

    variants = (
        (
            "eq. (19) as printed",
            kv_as_printed,
            "sqrt(...)/(N_m C_M) is ~1e-4, so -N_v C_E dominates",
        ),
        ("critical damping", kv_crit, "the motor's back-EMF N_v C_E already over-damps the joint"),
    )
    rows = [
        Row(
            f"joint {i + 1} Kv, {label}",
            TABLE4["Kv"][i],
            kv[i],
            _kv_unit(plant, i),
            note=f"negative: {why}" if float(kv[i]) < 0 else "",
        )
        for label, kv, why in variants
        for i in range(n)
    ]

    poles = np.asarray(decoupled_joint_poles(Kp, Kv_printed, H_diag, motors))
    poles0 = np.asarray(decoupled_joint_poles(Kp, jnp.zeros(n), H_diag, motors))
    emf = np.asarray(motors.back_emf_gain())
    tables = [
        Table(
            "Eq. (19) inverted: omega0 that gives each printed Kp, with H_ii at q0 and with H_ii "
            "dropped (motor inertia only)",
            [
                "joint",
                "H_ii(q0)",
                "N_v N_m J_M",
                "Kp (Table 4)",
                "omega0, J_eff = H_ii + NvNmJM",
                "omega0, J_eff = NvNmJM",
            ],
            [
                [
                    i + 1,
                    float(H_diag[i]),
                    float(motors.reflected_inertia()[i]),
                    float(Kp[i]),
                    float(w_full[i]),
                    float(w_motor[i]),
                ]
                for i in range(n)
            ],
        ),
        Table(
            "Decoupled joint closed-loop poles under Table 4's gains (no delay), read in SI units",
            [
                "joint",
                "N_v C_E",
                "slow pole (Kv printed)",
                "fast pole (Kv printed)",
                "slow pole (Kv = 0)",
                "time constant, Kv printed [s]",
            ],
            [
                [
                    i + 1,
                    float(emf[i]),
                    float(poles[i, 0].real),
                    float(poles[i, 1].real),
                    float(poles0[i, 0].real),
                    float(-1.0 / poles[i, 0].real),
                ]
                for i in range(n)
            ],
        ),
    ]
    spread = float(np.max(w_full) / np.min(w_full))
    findings = [
        f"No single omega0 reproduces Table 4's Kp: the omega0 that does ranges over a factor "
        f"{spread:.3g} across joints ({float(np.min(w_full)):.4g} to {float(np.max(w_full)):.4g} "
        "rad/s with H_ii at q0). The paper does not state omega0.",
        f"Joints 1 and 2 share Kp = {TABLE4['Kp'][0]} in Table 4, which eq. (19) gives only if "
        f"H_ii is dropped: at q0, H_11 = {float(H_diag[0]):.4g} kg and H_22 = "
        f"{float(H_diag[1]):.4g} kg (joint 1 carries every link, joint 2 all but the first).",
        "Kv does not follow from eq. (19) either way: for the omega0 that reproduce Kp, the "
        f"printed formula gives Kv in [{float(jnp.min(kv_as_printed)):.4g}, "
        f"{float(jnp.max(kv_as_printed)):.4g}] and the critical-damping derivation in "
        f"[{float(jnp.min(kv_crit)):.4g}, {float(jnp.max(kv_crit)):.4g}] (both close to -N_v C_E), "
        f"while Table 4 lists Kv in [{min(TABLE4['Kv']):.4g}, {max(TABLE4['Kv']):.4g}].",
        "Read in SI units, Table 4's gains give extremely slow joints: the slow closed-loop pole "
        f"is about -Kp/(N_v C_E + Kv), time constants {float(np.min(-1 / poles[:, 0].real)):.3g} "
        f"to {float(np.max(-1 / poles[:, 0].real)):.3g} s against a 20 s task. Either the paper's "
        "gains are in other units (mm for prismatic joints would scale Kp by 1e3) or the printed "
        "values are not the ones simulated.",
        "Library default (`jaxdelay.control.eq19_gains`): eq. (19)'s Kp with the critical-damping "
        "Kv clipped at 0, because the dimensionally consistent derivation is the only one whose "
        "result can be checked (it places a double pole at -omega0/2), and a negative Kv would "
        "cancel the motor's own damping with positive velocity feedback.",
    ]
    return Section(
        key="gains",
        title="Gains: eq. (19) and Table 4",
        text=(
            "Eq. (19) needs H_ii and omega0; the paper gives neither. H_ii is taken at the initial "
            "configuration q0 = (0, -17 mm, 0, 1 mm, 0) and omega0 is solved for from each printed "
            "Kp, so every Kp reproduces by construction and the comparison is about omega0 and Kv."
        ),
        rows=rows,
        tables=tables,
        findings=findings,
    )


def _kv_unit(plant: Plant, i: int) -> str:
    return "V s/m" if plant.chain.joint_types[i] == "P" else "V s/rad"
