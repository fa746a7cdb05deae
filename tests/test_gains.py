"""Eq. (19) gains: the critical-damping derivation checked on the plant's own linearisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.control import (
    decoupled_joint_poles,
    eq19_gains,
    eq19_gains_printed,
    kp_eq19,
    kv_critical,
    omega0_from_kp,
)
from jaxdelay.model import DCMotors, OpenChain, Plant, join_state, split_state
from jaxdelay.paper import paper_motors
from jaxdelay.paper.printed import TABLE4


def _one_joint(mass=2.0):
    chain = OpenChain(
        "P",
        axes=[[1, 0, 0]],
        link_vectors=[[0.1, 0, 0]],
        com=[[0.05, 0, 0]],
        masses=[mass],
        gravity=(0, 0, -9.81),
    )
    motors = DCMotors(
        R_R=[2.0], J_M=[1e-5], N_v=[20.0], C_M=[0.05], C_E=[0.05], N_m=[20.0], F=[1e-4]
    )
    return Plant(chain, motors)


@pytest.mark.parametrize("omega0", [50.0, 400.0])
def test_critical_damping_gives_double_pole_at_half_omega0(omega0):
    """Eigenvalues of the closed loop's Jacobian (autodiff of the plant) equal -omega0/2 twice."""
    plant = _one_joint()
    H = jnp.diag(plant.chain.inertia_matrix(jnp.zeros(1)))
    Kp, Kv = eq19_gains(H, plant.motors, omega0, clip_kv=False)

    def closed_loop(x):
        q, qd = split_state(x)
        return plant(x, -Kp * q - Kv * qd)

    J = jax.jacfwd(closed_loop)(join_state(jnp.zeros(1), jnp.zeros(1)))
    eig = np.linalg.eigvals(np.asarray(J))
    # a double root splits by sqrt(rounding): compare to 1e-6 relative
    np.testing.assert_allclose(eig, [-omega0 / 2, -omega0 / 2], rtol=1e-6)
    np.testing.assert_allclose(
        np.sort_complex(np.asarray(decoupled_joint_poles(Kp, Kv, H, plant.motors))[0]),
        [-omega0 / 2, -omega0 / 2],
        rtol=1e-6,
    )


def test_kp_formula_by_hand_and_inverse():
    m = paper_motors()
    H = jnp.asarray([1.01, 0.81, 0.0157, 0.11, 5e-7])
    Kp = kp_eq19(H, m, 100.0)
    # joint 1 by hand: (50)^2 (1.01 + 473*115*6.5e-6) * 8.4 / (115 * 2.02e4)
    np.testing.assert_allclose(
        Kp[0], 2500 * (1.01 + 473 * 115 * 6.5e-6) * 8.4 / (115 * 2.02e4), rtol=1e-14
    )
    np.testing.assert_allclose(omega0_from_kp(Kp, H, m), 100.0, rtol=1e-14)
    # the printed Kv with F = 0: 2 sqrt(Kp J R) / (N_m C_M) - N_v C_E
    _, kv = eq19_gains_printed(H, m, 100.0)
    J = 1.01 + 473 * 115 * 6.5e-6
    np.testing.assert_allclose(
        kv[0], 2 * np.sqrt(float(Kp[0]) * J * 8.4) / (115 * 2.02e4) - 473 * 2.12e-3, rtol=1e-12
    )


def test_paper_motors_need_negative_kv_and_default_clips():
    m = paper_motors()
    H = jnp.asarray([1.01, 0.81, 0.0157, 0.11, 5e-7])
    Kp = jnp.asarray(TABLE4["Kp"])
    assert bool(jnp.all(kv_critical(Kp, H, m) < 0))
    _, Kv = eq19_gains(H, m, omega0_from_kp(Kp, H, m))
    np.testing.assert_array_equal(Kv, 0.0)


def test_poles_match_numpy_roots():
    m = paper_motors()
    H = jnp.asarray([1.01, 0.81, 0.0157, 0.11, 5e-7])
    Kp, Kv = jnp.asarray(TABLE4["Kp"]), jnp.asarray(TABLE4["Kv"])
    poles = np.asarray(decoupled_joint_poles(Kp, Kv, H, m))
    g = np.asarray(m.R_R / (m.N_m * m.C_M))
    for i in range(5):
        coeffs = [
            float((H[i] + m.reflected_inertia()[i]) * g[i]),
            float(m.back_emf_gain()[i] + Kv[i]),
            float(Kp[i]),
        ]
        np.testing.assert_allclose(
            np.sort_complex(poles[i]), np.sort_complex(np.roots(coeffs)), rtol=1e-9
        )


def test_gain_validation():
    m = paper_motors()
    with pytest.raises(ValueError, match="omega0 must be > 0"):
        kp_eq19(jnp.ones(5), m, -1.0)
    with pytest.raises(ValueError, match=r"H_diag must have shape \(5,\)"):
        kp_eq19(jnp.ones(3), m, 10.0)
    with pytest.raises(ValueError, match="H_diag must be finite"):
        kp_eq19(jnp.asarray([1, 1, np.nan, 1, 1]), m, 10.0)
