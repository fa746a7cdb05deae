"""Coupled robot-actuator plant, eqs. (10)-(11)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.model import OpenChain, Plant, join_state
from jaxdelay.paper import paper_chain, paper_motors, paper_plant

RNG = np.random.default_rng(2)


@pytest.fixture(scope="module")
def plant():
    return paper_plant()


def _eq11_as_printed(plant, x, u):
    """Eq. (11) transcribed literally, in the motor states (theta_i, theta_i'), for t_i = 1.

    A = diag(A_i), B = diag(b_i), F = diag(d_i) (2n x n), T = diag(T_i) with T_i = (0 t_i);
    x' = [A + F (I - H T F)^-1 H T A] x + F (I - H T F)^-1 h + [B + F (I - H T F)^-1 H T B] u.
    """
    n = plant.n
    m = plant.motors
    A = jax.scipy.linalg.block_diag(*[jnp.array([[0.0, 1.0], [0.0, a]]) for a in m.a22()])
    B = jax.scipy.linalg.block_diag(*[jnp.array([[0.0], [b]]) for b in m.b2()])
    F = jax.scipy.linalg.block_diag(*[jnp.array([[0.0], [d]]) for d in m.d2()])
    T = jax.scipy.linalg.block_diag(*[jnp.array([[0.0, 1.0]]) for _ in range(n)])
    q, qd = x[0::2], x[1::2]
    H = plant.chain.inertia_matrix(q)
    h = plant.chain.bias_forces(q, qd)
    M = jnp.linalg.inv(jnp.eye(n) - H @ T @ F)
    An = (A + F @ M @ H @ T @ A) @ x + F @ M @ h
    Bn = B + F @ M @ H @ T @ B
    return An + Bn @ u


def test_plant_equals_eq11_as_printed(plant):
    f = eqx.filter_jit(plant.__call__)
    g = eqx.filter_jit(lambda x, u: _eq11_as_printed(plant, x, u))
    for _ in range(4):
        x = jnp.asarray(RNG.normal(scale=0.3, size=10))
        u = jnp.asarray(RNG.normal(size=5))
        np.testing.assert_allclose(f(x, u), g(x, u), rtol=1e-10, atol=1e-6)


def test_at_rest_without_input_or_gravity():
    plant = Plant(paper_chain(gravity=(0.0, 0.0, 0.0)), paper_motors())
    f = eqx.filter_jit(plant.__call__)
    q = jnp.asarray(RNG.uniform(-0.5, 0.5, 5))
    xdot = f(join_state(q, jnp.zeros(5)), jnp.zeros(5))
    np.testing.assert_array_equal(xdot, 0.0)


@pytest.mark.parametrize("t1", [1.0, 2.5])
def test_constant_voltage_reaches_actuator_steady_velocity(t1):
    """U on prismatic joint 1 (no gravity): q1' -> -b2 U / (a22 t1), the actuator's steady speed
    theta' = -b2 U / a22 divided by the transfer coefficient."""
    plant = Plant(paper_chain(gravity=(0.0, 0.0, 0.0)), paper_motors(), transfer=[t1, 1, 1, 1, 1])
    U = 2.0
    u = jnp.asarray([U, 0.0, 0.0, 0.0, 0.0])
    # joint 1's time constant is ~5e-6 s: 40 of them. dt must keep RK4 stable for joint 5 too
    # (a22 = -4.2e7 1/s), whose roundoff-level coupling (1e-13) would otherwise blow up.
    dt, steps = 2e-8, 10_000

    def step(x, _):
        k1 = plant(x, u)
        k2 = plant(x + 0.5 * dt * k1, u)
        k3 = plant(x + 0.5 * dt * k2, u)
        k4 = plant(x + dt * k3, u)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    x, _ = jax.jit(lambda x: jax.lax.scan(step, x, None, length=steps))(jnp.zeros(10))
    m = plant.motors
    expected = -m.b2()[0] * U / (m.a22()[0] * t1)
    np.testing.assert_allclose(x[1], expected, rtol=1e-9)
    np.testing.assert_allclose(x[3::2], 0.0, atol=1e-12)  # the other joints stay at rest


def test_jacobian_matches_finite_differences_and_vmaps(plant):
    x = jnp.asarray(RNG.normal(scale=0.2, size=10))
    u = jnp.asarray(RNG.normal(size=5))
    jac = jax.jit(jax.jacfwd(plant.__call__))(x, u)
    f = jax.jit(plant.__call__)
    eps = 1e-6
    for j in (2, 5):
        e = jnp.zeros(10).at[j].set(eps)
        fd = (f(x + e, u) - f(x - e, u)) / (2 * eps)
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-3)
    xs = jnp.stack([x, 2 * x, -x])
    batched = jax.jit(jax.vmap(plant.__call__, in_axes=(0, None)))(xs, u)
    np.testing.assert_allclose(batched[1], f(2 * x, u), rtol=1e-12)


def test_plant_validation():
    chain3 = OpenChain(
        "PRP", axes=np.eye(3), link_vectors=np.eye(3), com=0.5 * np.eye(3), masses=[1.0, 1.0, 1.0]
    )
    with pytest.raises(ValueError, match="motors has 5 actuators but chain has 3 joints"):
        Plant(chain3, paper_motors())
    with pytest.raises(ValueError, match="transfer must be nonzero"):
        Plant(paper_chain(), paper_motors(), transfer=[1, 1, 0, 1, 1])
    with pytest.raises(ValueError, match="chain must be an OpenChain"):
        Plant("robot", paper_motors())
    plant = paper_plant()
    with pytest.raises(ValueError, match=r"x must have shape \(10,\)"):
        plant(jnp.zeros(5), jnp.zeros(5))
    with pytest.raises(ValueError, match=r"u must have shape \(5,\)"):
        plant(jnp.zeros(10), jnp.zeros(4))
    with pytest.raises(ValueError, match=r"q must have shape \(5,\)"):
        plant.chain.inertia_matrix(jnp.zeros(3))


def test_plant_and_its_jacobians_match_the_lagrangian_plant(plant):
    """f, df/dx, df/du (implicit-function JVP rule over the recursive model) against the plant as
    computed before: autodiff Lagrangian and plain autodiff through the solve."""
    from jaxdelay.model.lagrangian import lagrangian_plant

    old = lagrangian_plant(plant)
    x = jnp.asarray(RNG.normal(scale=0.3, size=10))
    u = jnp.asarray(RNG.normal(size=5))

    def all_of(p):
        jac = jax.jacfwd(p.__call__, argnums=(0, 1))
        return eqx.filter_jit(lambda x, u: (p(x, u), *jac(x, u)))(x, u)

    for new, ref in zip(all_of(plant), all_of(old), strict=True):
        np.testing.assert_allclose(new, ref, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


def _plain_autodiff_plant(u):
    """f(p, x) by plain autodiff through the same solve (no custom derivative rule)."""
    from jaxdelay.model.plant import solve_coupled

    def plain(p, x):
        q, qd = x[0::2], x[1::2]
        return join_state(qd, solve_coupled(p, q, qd, u))

    return plain


def test_plant_derivatives_in_parameters(plant):
    """Reverse mode through the custom JVP in the parameters (motors, masses, symmetric inertias,
    link vectors) against plain autodiff of the same solve."""
    x = jnp.asarray(RNG.normal(scale=0.3, size=10))
    u = jnp.asarray(RNG.normal(size=5))
    plain = _plain_autodiff_plant(u)

    def loss(p, x, f):
        return jnp.sum(jnp.sin(1e-4 * f(p, x)))

    g_new = eqx.filter_jit(jax.grad(lambda p: loss(p, x, lambda p, x: p(x, u))))(plant)
    g_ref = eqx.filter_jit(jax.grad(lambda p: loss(p, x, plain)))(plant)
    sym = lambda a: a + jnp.swapaxes(a, -1, -2)  # noqa: E731  (only symmetric tensors are valid)
    for new, ref in [
        (g_new.motors.J_M, g_ref.motors.J_M),
        (g_new.motors.C_E, g_ref.motors.C_E),
        (g_new.chain.masses, g_ref.chain.masses),
        (sym(g_new.chain.inertias), sym(g_ref.chain.inertias)),
        (g_new.chain.link_vectors, g_ref.chain.link_vectors),
    ]:
        np.testing.assert_allclose(new, ref, rtol=0, atol=1e-10 * float(jnp.max(jnp.abs(ref))))


@pytest.mark.slow
def test_plant_second_derivatives(plant):
    """Hessian in x through the custom JVP (forward over forward) against plain autodiff."""
    x = jnp.asarray(RNG.normal(scale=0.3, size=10))
    u = jnp.asarray(RNG.normal(size=5))
    plain = _plain_autodiff_plant(u)
    h_new = eqx.filter_jit(jax.hessian(lambda x: plant(x, u)[3]))(x)
    h_ref = eqx.filter_jit(jax.hessian(lambda x: plain(plant, x)[3]))(x)
    np.testing.assert_allclose(h_new, h_ref, rtol=0, atol=1e-10 * float(jnp.max(jnp.abs(h_ref))))
