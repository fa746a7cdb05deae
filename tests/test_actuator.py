"""Actuator model, eqs. (5)-(7), against the physical equations and the paper's Table 3."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.model import DCMotors, actuator_matrices
from jaxdelay.paper import paper_motors
from jaxdelay.paper.actuator_section import EQ7
from jaxdelay.paper.printed import TABLE3
from jaxdelay.paper.typo_search import explain

RNG = np.random.default_rng(0)


def _random_motors(n=4):
    return DCMotors(
        R_R=RNG.uniform(1, 20, n),
        J_M=RNG.uniform(1e-7, 1e-5, n),
        N_v=RNG.uniform(50, 500, n),
        C_M=RNG.uniform(0.01, 1.0, n),
        C_E=RNG.uniform(1e-3, 1e-1, n),
        N_m=RNG.uniform(50, 500, n),
        F=RNG.uniform(0, 1e-3, n),
    )


def test_state_space_matches_mechanical_and_electrical_equations():
    """x' = A x + b U + d M equals eq. (5) with I_R = (U - C_E N_v theta') / R_R (L_R = 0)."""
    m = _random_motors()
    A, b, d = actuator_matrices(m)
    theta, dtheta, U, M = (RNG.normal(size=m.n) for _ in range(4))
    current = (U - m.C_E * m.N_v * dtheta) / m.R_R
    ddtheta = (m.C_M * m.N_m * current - m.F * dtheta - M) / (m.N_v * m.N_m * m.J_M)
    x = jnp.stack([theta, dtheta], -1)
    xdot = jnp.einsum("nij,nj->ni", A, x) + b * U[:, None] + d * M[:, None]
    np.testing.assert_allclose(xdot[:, 0], dtheta, rtol=1e-14)
    np.testing.assert_allclose(xdot[:, 1], ddtheta, rtol=1e-12)
    # eq. (7) prints A[1, 0] = 1; the derivation from eq. (5) has no theta term.
    np.testing.assert_array_equal(A[:, 1, 0], 0.0)


@pytest.mark.parametrize("joint", [0, 1, 4])
def test_table3_a22_b2_reproduced_for_consistent_actuators(joint):
    m = paper_motors()
    np.testing.assert_allclose(m.a22()[joint], TABLE3["a22"][joint], rtol=5e-3)
    np.testing.assert_allclose(m.b2()[joint], TABLE3["b2"][joint], rtol=5e-3)


def test_table3_d2_is_not_eq7_but_one_over_nv_jm_cm():
    m = paper_motors()
    printed = np.asarray(TABLE3["d2"])
    for j in (0, 1, 2, 4):  # joint 4 has the N_v typo, see below
        assert abs(float(m.d2()[j]) / printed[j]) > 2  # eq. (7) does not give Table 3
        np.testing.assert_allclose(1 / (m.N_v[j] * m.J_M[j] * m.C_M[j]), printed[j], rtol=5e-3)


def test_typo_search_finds_nv_974_for_actuator_4():
    """With Table 3's d2 formula, one change, N_v = 974 (printed 994), reproduces actuator 4."""
    m = paper_motors()
    quantities = dict(EQ7, d2=lambda p: 1 / (p["N_v"] * p["J_M"] * p["C_M"]))
    params = {k: float(getattr(m, k)[3]) for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")}
    printed = {k: TABLE3[k][3] for k in ("a22", "b2", "d2")}
    found = explain(quantities, params, printed)
    assert len(found) == 1 and list(found[0]["changes"]) == ["N_v"]
    np.testing.assert_allclose(found[0]["changes"]["N_v"]["required"], 974, rtol=1e-3)
    # the tabulated parameters themselves need no change for actuator 1
    params1 = {k: float(getattr(m, k)[0]) for k in params}
    assert explain(quantities, params1, {k: TABLE3[k][0] for k in printed}) == []


def test_motor_validation_names_the_parameter():
    good = dict(R_R=[1.0], J_M=[1.0], N_v=[1.0], C_M=[1.0], C_E=[1.0], N_m=[1.0])
    with pytest.raises(ValueError, match="R_R must be > 0"):
        DCMotors(**{**good, "R_R": [-1.0]})
    with pytest.raises(ValueError, match="J_M must be finite"):
        DCMotors(**{**good, "J_M": [np.nan]})
    with pytest.raises(ValueError, match=r"N_m must have shape \(1,\)"):
        DCMotors(**{**good, "N_m": [1.0, 2.0]})
    with pytest.raises(ValueError, match="F must be >= 0"):
        DCMotors(**good, F=[-1.0])
    with pytest.raises(ValueError, match="unknown parameter"):
        paper_motors().replace(L_R=1.0)


def test_scalar_parameters_broadcast_to_every_joint():
    per_joint = DCMotors(
        R_R=[8.4] * 3,
        J_M=[6.5e-6] * 3,
        N_v=[473.0] * 3,
        C_M=[2.0e4] * 3,
        C_E=[2.1e-3] * 3,
        N_m=[115.0] * 3,
        F=[0.0] * 3,
    )
    scalars = DCMotors(8.4, 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0, n=3)
    mixed = DCMotors([8.4, 8.4, 8.4], 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0)
    for motors in (scalars, mixed):
        assert motors.n == 3
        for a, b in zip(actuator_matrices(motors), actuator_matrices(per_joint)):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(scalars.replace(R_R=2.0).R_R, [2.0, 2.0, 2.0])
    # a scalar leaf under vmap: one motor set per resistance, each broadcast to 3 joints
    a22 = jax.vmap(lambda r: DCMotors(r, 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0, n=3).a22())(
        jnp.asarray([4.2, 8.4])
    )
    assert a22.shape == (2, 3)
    np.testing.assert_allclose(a22[1], per_joint.a22(), rtol=1e-15)
    with pytest.raises(ValueError, match="every parameter is a scalar.*pass n="):
        DCMotors(8.4, 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0)
    with pytest.raises(ValueError, match=r"DCMotors.R_R must have shape \(2,\)"):
        DCMotors([8.4, 8.4, 8.4], 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0, n=2)
    with pytest.raises(ValueError, match="n must be a number of joints >= 1"):
        DCMotors(8.4, 6.5e-6, 473.0, 2.0e4, 2.1e-3, 115.0, n=0)
