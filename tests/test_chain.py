"""Open chain dynamics (eqs. 4, 8) against closed forms and conservation of energy."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.model import OpenChain
from jaxdelay.paper import paper_chain

RNG = np.random.default_rng(1)


def _random_chain(types="RPRRP"):
    n = len(types)
    inertias = []
    for _ in range(n):
        a = RNG.normal(size=(3, 3))
        inertias.append(0.01 * (a @ a.T + 0.1 * np.eye(3)))
    return OpenChain(
        types,
        axes=RNG.normal(size=(n, 3)),
        link_vectors=RNG.normal(scale=0.3, size=(n, 3)),
        com=RNG.normal(scale=0.15, size=(n, 3)),
        masses=RNG.uniform(0.1, 2.0, n),
        inertias=np.stack(inertias),
        gravity=(0.0, 0.0, -9.81),
    )


@pytest.mark.parametrize("make", [paper_chain, _random_chain])
def test_inertia_matrix_symmetric_positive_definite(make):
    chain = make()
    qs = jnp.asarray(RNG.uniform(-np.pi, np.pi, size=(32, chain.n)))
    H = jax.jit(jax.vmap(chain.inertia_matrix))(qs)
    np.testing.assert_allclose(H, jnp.swapaxes(H, 1, 2), atol=1e-14)
    assert float(jnp.min(jnp.linalg.eigvalsh(H))) > 0
    # H is the Hessian of the kinetic energy in q' (the Lagrangian's definition of it)
    hess = jax.jit(jax.vmap(jax.hessian(chain.kinetic_energy, argnums=1)))(qs, jnp.zeros_like(qs))
    np.testing.assert_allclose(H, hess, rtol=1e-12, atol=1e-15)


def test_planar_two_link_arm_closed_form():
    """Textbook RR arm in the vertical x-y plane, gravity -y (Spong, Hutchinson, Vidyasagar)."""
    m1, m2, l1, l2, lc1, lc2, I1, I2, g = 1.3, 0.7, 0.5, 0.4, 0.2, 0.15, 0.03, 0.02, 9.81
    inertia = lambda I: np.diag([0.0, 0.0, I])  # noqa: E731  (only the z entry matters)
    chain = OpenChain(
        "RR",
        axes=[[0, 0, 1], [0, 0, 1]],
        link_vectors=[[l1, 0, 0], [l2, 0, 0]],
        com=[[lc1, 0, 0], [lc2, 0, 0]],
        masses=[m1, m2],
        inertias=[inertia(I1), inertia(I2)],
        gravity=(0.0, -g, 0.0),
    )
    inertia_matrix, bias_forces = (
        eqx.filter_jit(chain.inertia_matrix),
        eqx.filter_jit(chain.bias_forces),
    )
    for _ in range(5):
        q, qd = RNG.uniform(-3, 3, 2), RNG.uniform(-2, 2, 2)
        c2 = np.cos(q[1])
        H11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
        H12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
        H22 = m2 * lc2**2 + I2
        hh = m2 * l1 * lc2 * np.sin(q[1])
        grav = [
            (m1 * lc1 + m2 * l1) * g * np.cos(q[0]) + m2 * lc2 * g * np.cos(q[0] + q[1]),
            m2 * lc2 * g * np.cos(q[0] + q[1]),
        ]
        h = [-hh * (2 * qd[0] * qd[1] + qd[1] ** 2) + grav[0], hh * qd[0] ** 2 + grav[1]]
        np.testing.assert_allclose(
            inertia_matrix(jnp.asarray(q)), [[H11, H12], [H12, H22]], rtol=1e-12
        )
        np.testing.assert_allclose(
            bias_forces(jnp.asarray(q), jnp.asarray(qd)), h, rtol=1e-11, atol=1e-12
        )


def test_cartesian_gantry_closed_form():
    """Two prismatic joints, axes at angle phi: H = [[m1+m2, m2 cos phi], [., m2]], h = gravity."""
    phi, m1, m2 = 0.7, 1.5, 0.4
    chain = OpenChain(
        "PP",
        axes=[[1, 0, 0], [np.cos(phi), 0, np.sin(phi)]],
        link_vectors=[[0.3, 0.1, 0], [0, 0.2, 0]],
        com=[[0.1, 0, 0], [0, 0.1, 0.05]],
        masses=[m1, m2],
        gravity=(0, 0, -9.81),
    )
    q = jnp.asarray([0.3, -0.2])
    H = eqx.filter_jit(chain.inertia_matrix)(q)
    np.testing.assert_allclose(H, [[m1 + m2, m2 * np.cos(phi)], [m2 * np.cos(phi), m2]], rtol=1e-14)
    h = eqx.filter_jit(chain.bias_forces)(q, jnp.asarray([1.0, 2.0]))
    np.testing.assert_allclose(h, [0.0, m2 * 9.81 * np.sin(phi)], atol=1e-13)


def test_paper_chain_forward_kinematics_by_hand():
    """At q0 = (0, -17 mm, 0, 1 mm, 0): end effector = sum of link vectors + prismatic offsets."""
    chain = paper_chain()
    ee = chain.end_effector(jnp.asarray([0.0, -0.017, 0.0, 0.001, 0.0]))
    np.testing.assert_allclose(ee, [0.2, -0.18 - 0.017, 0.17 + 0.001 + 0.165 + 0.2], atol=1e-15)
    # rotating joint 3 (axis x) by pi/2 turns the distal z-links towards -y
    ee = chain.end_effector(jnp.asarray([0.0, 0.0, np.pi / 2, 0.0, 0.0]))
    np.testing.assert_allclose(ee, [0.2, -0.18 - 0.535, 0.0], atol=1e-14)


def _rk4_energy_drift(chain, q0, qd0, dt, steps):
    def f(y):
        q, qd = jnp.split(y, 2)
        return jnp.concatenate([qd, chain.forward_dynamics(q, qd, jnp.zeros_like(q))])

    def step(y, _):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y, chain.energy(*jnp.split(y, 2))

    y0 = jnp.concatenate([q0, qd0])
    _, energies = jax.jit(lambda y: jax.lax.scan(step, y, None, length=steps))(y0)
    e0 = eqx.filter_jit(chain.energy)(q0, qd0)
    kinetic0 = eqx.filter_jit(chain.kinetic_energy)(q0, qd0)
    return float(jnp.max(jnp.abs(energies - e0)) / kinetic0)


def test_energy_conserved_by_unactuated_chain():
    """Frictionless, unactuated chain under gravity: T + V constant (4 s, 20 000 RK4 steps)."""
    chain = _random_chain("RPR")
    q0 = jnp.asarray(RNG.uniform(-1, 1, 3))
    qd0 = jnp.asarray(RNG.uniform(-1, 1, 3))
    drift = _rk4_energy_drift(chain, q0, qd0, dt=2e-4, steps=20_000)
    assert drift < 1e-8, drift


def test_chain_validation_names_the_parameter():
    ok = dict(axes=[[0, 0, 1]], link_vectors=[[1, 0, 0]], com=[[0.5, 0, 0]], masses=[1.0])
    with pytest.raises(ValueError, match=r"joint_types\[0\] = 'X'"):
        OpenChain("X", **ok)
    with pytest.raises(ValueError, match="masses must be > 0"):
        OpenChain("R", **{**ok, "masses": [0.0]})
    with pytest.raises(ValueError, match="axes must be nonzero"):
        OpenChain("R", **{**ok, "axes": [[0, 0, 0]]})
    with pytest.raises(ValueError, match=r"link_vectors must have shape \(1, 3\)"):
        OpenChain("R", **{**ok, "link_vectors": [[1, 0]]})
    with pytest.raises(ValueError, match="com must be finite"):
        OpenChain("R", **{**ok, "com": [[np.inf, 0, 0]]})
    with pytest.raises(ValueError, match="symmetric"):
        OpenChain("R", **ok, inertias=[[[1, 2, 0], [0, 1, 0], [0, 0, 1]]])
    with pytest.raises(ValueError, match="positive semi-definite"):
        OpenChain("R", **ok, inertias=[np.diag([1.0, -1.0, 1.0])])


# ---- recursive algorithms (CRBA, RNEA) against the autodiff Lagrangian (the reference) ----


def _planar_arm():
    return OpenChain(
        "RR",
        axes=[[0, 0, 1], [0, 0, 1]],
        link_vectors=[[0.5, 0, 0], [0.4, 0, 0]],
        com=[[0.2, 0, 0], [0.15, 0, 0]],
        masses=[1.3, 0.7],
        inertias=[np.diag([0.0, 0.0, 0.03]), np.diag([0.0, 0.0, 0.02])],
        gravity=(0.0, -9.81, 0.0),
    )


@pytest.mark.parametrize("make", [paper_chain, _planar_arm, _random_chain])
def test_recursive_dynamics_match_autodiff_lagrangian(make):
    """H (CRBA), h and g (RNEA) equal the Hessian-of-the-Lagrangian formulas to 1e-12."""
    from jaxdelay.model.lagrangian import lagrangian_reference

    chain = make()
    ref = lagrangian_reference(chain)
    qs = jnp.asarray(RNG.uniform(-np.pi, np.pi, size=(6, chain.n)))
    qds = jnp.asarray(RNG.uniform(-3, 3, size=(6, chain.n)))

    def terms(c):
        return jax.vmap(
            lambda q, qd: (c.inertia_matrix(q), c.bias_forces(q, qd), c.gravity_forces(q))
        )(qs, qds)

    new = jax.jit(lambda: (*terms(chain), *jax.vmap(chain.dynamics_terms)(qs, qds)))()
    for got, want in zip(new[:3], jax.jit(lambda: terms(ref))(), strict=True):
        scale = float(jnp.max(jnp.abs(want)))
        assert scale > 0
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale)
    # dynamics_terms is (H, h) in one call
    np.testing.assert_array_equal(new[3], new[0])
    np.testing.assert_array_equal(new[4], new[1])


def test_inverse_dynamics_and_its_analytic_derivatives():
    """tau = H q'' + h; d tau / d(q, q') in closed form against jax.jacfwd of the recursion
    (random R/P chain with full inertia tensors; the paper robot's go through the plant tests)."""
    chain = _random_chain()
    q, qd, qdd = (jnp.asarray(RNG.uniform(-2, 2, chain.n)) for _ in range(3))
    tau = eqx.filter_jit(chain.inverse_dynamics)(q, qd, qdd)
    H, h = eqx.filter_jit(chain.dynamics_terms)(q, qd)
    np.testing.assert_allclose(tau, H @ qdd + h, rtol=1e-12, atol=1e-12)
    dq, dqd = eqx.filter_jit(chain.inverse_dynamics_derivatives)(q, qd, qdd)
    jac = jax.jacfwd(lambda c, *a: c.inverse_dynamics(*a), argnums=(1, 2))
    ad_q, ad_qd = eqx.filter_jit(jac)(chain, q, qd, qdd)
    np.testing.assert_allclose(dq, ad_q, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(ad_q))))
    np.testing.assert_allclose(dqd, ad_qd, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(ad_qd))))
