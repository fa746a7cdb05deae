"""Gradients through the adaptive Rodas4 solve (jaxdelay.solver.adaptive_gradient): the replay
(reverse mode) and forward mode against each other, the checkpointed while loop, central finite
differences and the method-of-steps closed form, on x' = a x + b x(t - tau), x = 1 for t <= 0."""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.solver.adaptive_gradient import (
    _linearised,
    _tangents,
    adaptive_loss_and_grad,
    replay_solve,
    solve_adaptive,
)
from jaxdelay.solver.history import ConstantHistory

T1 = 3.0
TS = jnp.linspace(0.0, T1, 7)


def field(t, x, xd, ab):
    return ab[0] * x + ab[1] * xd


def loss(p, gradient, rtol):
    """sum_k x(t_k)^2 of the adaptive solve, p = (a, b, tau); and the solution."""
    sol = solve_adaptive(field, jnp.ones(1), p[2], T1, args=(p[0], p[1]), rtol=rtol,
                         atol=rtol * 1e-2, saveat=TS, gradient=gradient)  # fmt: skip
    return jnp.sum(sol.xs**2), sol.dense


# one compiled program per gradient path (rtol is traced); the forward-mode one also serves as
# the loss of the finite differences
@functools.cache
def replay():
    return jax.jit(jax.value_and_grad(lambda p, rtol: loss(p, "replay", rtol), has_aux=True))


@functools.cache
def forward():
    return jax.jit(
        lambda p, rtol: adaptive_loss_and_grad(
            lambda q, g: loss(q, g, rtol)[0], p, gradient="forward"
        )  # fmt: skip
    )


def central(p, i, rtol, h=1e-3):
    f = forward()
    return (f(p.at[i].add(h), rtol)[0] - f(p.at[i].add(-h), rtol)[0]) / (2 * h)


def pure_delay(b, tau, t):
    """x' = b x(t - tau): sum_k b^k (t - (k - 1) tau)_+^k / k! and its (d/db, d/dtau)."""
    x = db = dtau = 0.0
    for k in range(int(t / tau) + 2):
        s = max(t - (k - 1) * tau, 0.0)
        x += b**k * s**k / math.factorial(k)
        if k >= 1:
            db += k * b ** (k - 1) * s**k / math.factorial(k)
            dtau -= (k - 1) * b**k * s ** (k - 1) / math.factorial(k - 1)
    return x, db, dtau


def test_replay_equals_forward_mode_and_the_solve():
    p = jnp.asarray([-0.8, 0.6, 0.7])
    (v_r, _), g_r = replay()(p, 1e-8)
    v_f, g_f = forward()(p, 1e-8)
    # the replay recomputes the same accepted steps: the same solution to rounding (the forward
    # mode's loss is the adaptive loop's, solve_dde's)
    np.testing.assert_allclose(v_r, v_f, rtol=1e-12)
    # both differentiate the same discrete solution
    np.testing.assert_allclose(g_r, g_f, rtol=1e-10)


def test_replay_is_the_discrete_adjoint_on_its_mesh():
    """Central differences in (a, b) of the replayed solution on a frozen mesh (that discrete
    solution, a smooth function of a and b) against the reverse mode. (Not in tau: the mesh's
    steps that end on breakpoints move with tau, so a frozen mesh is not one at another tau.)"""
    p = jnp.asarray([-0.8, 0.6, 0.7])
    (_, mesh), g_adaptive = replay()(p, 1e-6)

    def frozen_loss(q, mesh):
        dense, _, _ = replay_solve(field, ConstantHistory(jnp.ones(1)), q[2], (q[0], q[1]), mesh,
                                   t0=0.0, t1=T1, jump_times=())  # fmt: skip
        return jnp.sum(dense.evaluate(TS) ** 2)

    frozen = jax.jit(jax.value_and_grad(frozen_loss))
    _, g = frozen(p, mesh)
    np.testing.assert_allclose(g, g_adaptive, rtol=1e-12)
    h = 1e-5
    for i in (0, 1):
        fd = (frozen(p.at[i].add(h), mesh)[0] - frozen(p.at[i].add(-h), mesh)[0]) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-8)


def test_gradient_against_closed_form_and_finite_differences():
    """a = 0: x(t_k) of the pure delay by the method of steps, d/db and d/dtau in closed form;
    every component against central differences of a tight solve."""
    b, tau = -1.1, 0.7
    p = jnp.asarray([0.0, b, tau])
    _, g = replay()(p, 1e-10)
    exact = np.zeros(2)
    for t in np.asarray(TS):
        x, db, dtau = pure_delay(b, tau, float(t))
        exact += 2 * x * np.asarray([db, dtau])
    np.testing.assert_allclose(np.asarray(g)[1:], exact, rtol=1e-8)
    # (step 1e-3: truncation ~1e-7 relative; rounding of a rtol-1e-10 loss / h ~1e-7)
    fd = np.asarray([central(p, i, 1e-10) for i in range(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_low_rank_jacobian_vjp_is_exact_for_a_rank_s_cotangent():
    """The step's Jacobian is differentiated through its cotangent's rank-6 decomposition (a
    Rosenbrock step's W = I / (gamma h) - J meets 6 linear solves): exact for such a cotangent."""
    n = 9
    rng = np.random.default_rng(0)
    m = jnp.asarray(rng.normal(size=(n, n)) / n)

    def vf(t, x, xd, args):
        return args * jnp.tanh(m @ x) * (1.0 + xd**2) + jnp.sin(t) * x

    problem = (vf, None, jnp.asarray(1.3), jnp.asarray(0.4))
    inputs = (problem, jnp.asarray(0.3), jnp.asarray(rng.normal(size=n)),
              jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=n)))  # fmt: skip
    cot = (jnp.asarray(rng.normal(size=n)),
           jnp.asarray(rng.normal(size=(n, 6)) @ rng.normal(size=(6, n))),
           jnp.asarray(rng.normal(size=n)))  # fmt: skip
    diff, static = eqx.partition(inputs, eqx.is_inexact_array)

    def plain(d):
        f0, tangents = _tangents(eqx.combine(d, static), jnp.eye(n + 1))
        return f0, tangents[:n].T, tangents[n]

    def low_rank(d):
        return _linearised(eqx.combine(d, static), 6)

    want, got = jax.jit(lambda d, c: (jax.vjp(plain, d)[1](c)[0], jax.vjp(low_rank, d)[1](c)[0]))(
        diff, cot
    )
    for w, g in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_replay_equals_the_checkpointed_while_loop():
    p = jnp.asarray([-0.8, 0.6, 0.7])
    _, g_r = replay()(p, 1e-8)
    g_w = jax.jit(jax.grad(lambda q: loss(q, "while", 1e-8)[0]))(p)
    np.testing.assert_allclose(g_r, g_w, rtol=1e-10)


def test_unknown_gradient_is_refused():
    with pytest.raises(ValueError, match="gradient must be one of"):
        solve_adaptive(field, jnp.ones(1), 0.5, T1, args=(0.0, 1.0), saveat=TS, gradient="x")
