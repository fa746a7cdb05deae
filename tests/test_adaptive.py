"""Adaptive Rodas4 path of solve_dde: closed forms by the method of steps, orders on step inputs,
the ODE limit, vmap, gradients against finite differences, and its failure flags."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxdelay.solver import RESULTS, solve_dde


def pure_delay(a, tau, t):
    """x' = a x(t - tau), x = 1 for t <= 0: sum_k a^k (t - (k - 1) tau)_+^k / k!."""
    return sum(
        a**k * max(t - (k - 1) * tau, 0.0) ** k / math.factorial(k) for k in range(int(t / tau) + 2)
    )


def step_response(a, tau, t_jump, t):
    """y' = a y(t - tau) + H(t - t_jump), y = 0 for t <= 0 (method of steps, closed form)."""
    return sum(
        a**k * max(t - t_jump - k * tau, 0.0) ** (k + 1) / math.factorial(k + 1)
        for k in range(int(max(t - t_jump, 0.0) / tau) + 2)
    )


def forced(a, b, t_jump):
    return lambda t, x, xd, args: a * xd + b * jnp.where(t >= t_jump, 1.0, 0.0)


@pytest.mark.parametrize("tau", [1.0, 0.7, 0.2 + 1e-3])
def test_pure_delay_matches_method_of_steps_closed_form(tau):
    ts = jnp.linspace(0.0, 3.0, 13)
    sol = solve_dde(
        lambda t, x, xd, a: -xd, jnp.ones(1), tau, 3.0, rtol=1e-10, atol=1e-12, saveat=ts
    )
    exact = np.array([pure_delay(-1.0, tau, float(t)) for t in ts])
    assert int(sol.result) == RESULTS.SUCCESSFUL
    np.testing.assert_allclose(np.asarray(sol.xs[:, 0]), exact, atol=2e-10)


def test_step_input_error_against_closed_form_falls_at_order_four_with_declared_jumps():
    """A jump at t = 0.37 (off every grid), tau = 0.3: error ~ steps^-4 once the jump and its
    echoes are declared; undeclared, the solver must shrink its steps around it instead."""
    a, b, t_jump, tau, t1 = -1.5, 1.0, 0.37, 0.3, 2.0
    ts = jnp.linspace(0.0, t1, 41)
    exact = np.array(
        [pure_delay(a, tau, float(t)) + b * step_response(a, tau, t_jump, float(t)) for t in ts]
    )
    steps, errors = [], []
    for rtol in (1e-5, 1e-7, 1e-9, 1e-11):
        sol = solve_dde(
            forced(a, b, t_jump),
            jnp.ones(1),
            tau,
            t1,
            rtol=rtol,
            atol=rtol,
            saveat=ts,
            jump_times=jnp.asarray([t_jump]),
        )
        steps.append(int(sol.num_steps))
        errors.append(np.max(np.abs(np.asarray(sol.xs[:, 0]) - exact)))
    slope = -np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert errors[-1] < 1e-10
    assert slope > 3.5, (steps, errors)
    undeclared = solve_dde(
        forced(a, b, t_jump), jnp.ones(1), tau, t1, rtol=1e-9, atol=1e-9, saveat=ts
    )
    err_undeclared = np.max(np.abs(np.asarray(undeclared.xs[:, 0]) - exact))
    assert err_undeclared < 1e-6  # error control still bounds it, at the cost of more steps
    assert int(undeclared.num_steps) + int(undeclared.num_rejected) > steps[2]


def test_zero_delay_is_the_ode_and_matches_expm():
    a0 = jnp.array([[-2.0, 1.0], [0.0, -1e5]])
    a1 = jnp.array([[0.5, 0.0], [1.0, -0.3]])
    x0 = jnp.array([1.0, -2.0])
    sol = solve_dde(
        lambda t, x, xd, args: a0 @ x + a1 @ xd,
        x0,
        0.0,
        1.5,
        rtol=1e-10,
        atol=1e-12,
        saveat=jnp.array([0.5, 1.5]),
    )
    exact = np.stack(
        [scipy.linalg.expm(np.asarray(a0 + a1) * t) @ np.asarray(x0) for t in (0.5, 1.5)]
    )
    np.testing.assert_allclose(np.asarray(sol.xs), exact, rtol=1e-8, atol=1e-12)


def test_stiff_linear_dde_matches_scipy_radau_method_of_steps():
    """Over 1000 steps fall in one delay here: the former ring-buffer history of the last 1024
    steps (the default) stopped with HISTORY_OVERFLOW; every accepted step is the history now."""
    from scipy.integrate import solve_ivp

    lam = np.array([-1.0, -3e3, -4e7])
    b = np.array([[0.0, 0.5, 0.0], [2e3, 0.0, 0.0], [0.0, 3e7, 0.0]])
    tau, t1 = 0.25, 1.0

    def rhs(t, x, xd):
        return lam * x - b @ xd + (t >= 0.4)

    prev, y, out = None, np.ones(3), {}
    samples = np.linspace(0.05, t1, 20)
    for m in range(round(t1 / tau)):
        ta, tb = m * tau, (m + 1) * tau
        d = (lambda s: np.ones(3)) if prev is None else (lambda s, p=prev: p(s - tau))
        r = solve_ivp(lambda s, yy, d=d: rhs(s, yy, d(s)), (ta, tb), y, method="Radau",
                      rtol=1e-11, atol=1e-13, dense_output=True, first_step=1e-9,
                      jac=lambda s, yy: np.diag(lam))  # fmt: skip
        for s in samples[(samples > ta - 1e-12) & (samples <= tb + 1e-12)]:
            out[float(s)] = r.sol(s)
        y, prev = r.y[:, -1], r.sol
    ref = np.stack([out[float(s)] for s in samples])
    lam_j, b_j = jnp.asarray(lam), jnp.asarray(b)
    sol = solve_dde(
        lambda t, x, xd, args: lam_j * x - b_j @ xd + jnp.where(t >= 0.4, 1.0, 0.0),
        jnp.ones(3),
        tau,
        t1,
        rtol=1e-8,
        atol=1e-11,
        saveat=jnp.asarray(samples),
        max_steps=8192,
        jump_times=jnp.asarray([0.4]),
    )
    assert int(sol.result) == 0
    window = np.asarray(sol.dense.t_start[: int(sol.num_steps)])
    assert np.max(np.searchsorted(window, window + tau) - np.arange(window.size)) > 1024
    np.testing.assert_allclose(np.asarray(sol.xs), ref, rtol=1e-6, atol=1e-9)


def test_vmap_over_delays_equals_single_solves():
    taus = jnp.array([0.0, 0.05, 0.3, 0.77])

    def final(tau):
        return solve_dde(forced(-1.0, 0.5, 0.6), jnp.ones(1), tau, 2.0, rtol=1e-8, atol=1e-10,
                         jump_times=jnp.asarray([0.6])).xs[-1, 0]  # fmt: skip

    batched = jax.jit(jax.vmap(final))(taus)
    single = np.array([float(final(t)) for t in taus])
    # batched linear algebra rounds differently, and a step decision may flip: equal to tolerance
    np.testing.assert_allclose(np.asarray(batched), single, rtol=1e-8)
    exact = np.array(
        [
            pure_delay(-1.0, float(t), 2.0) + 0.5 * step_response(-1.0, float(t), 0.6, 2.0)
            for t in taus[1:]
        ]
    )
    np.testing.assert_allclose(single[1:], exact, atol=1e-7)


def closed_form_jnp(a, tau, t_jump, t, terms=25):
    """pure_delay + step_response written in jnp, so jax.grad gives the exact derivatives."""
    k = jnp.arange(float(terms))
    fact = jnp.exp(jax.scipy.special.gammaln(k + 1.0))
    x = jnp.sum(a**k * jnp.maximum(t - (k - 1.0) * tau, 0.0) ** k / fact)
    y = jnp.sum(a**k * jnp.maximum(t - t_jump - k * tau, 0.0) ** (k + 1.0) / (fact * (k + 1.0)))
    return x + y


def test_gradient_in_gain_and_delay_matches_the_closed_form_derivative():
    """d/da and d/dtau of a loss through the adaptive solve (moving breakpoints t_j + k tau,
    outputs that sit on breakpoints) against jax.grad of the closed form and finite differences."""
    ts = jnp.linspace(0.0, 2.0, 21)

    def loss(params, rtol=1e-9):
        a, tau = params
        sol = solve_dde(forced(a, 1.0, 0.37), jnp.ones(1), tau, 2.0, rtol=rtol, atol=rtol * 1e-2,
                        saveat=ts, jump_times=jnp.asarray([0.37]))  # fmt: skip
        return jnp.sum(sol.xs[:, 0] ** 2) / ts.size

    def exact(params):
        a, tau = params
        return jnp.sum(jax.vmap(lambda t: closed_form_jnp(a, tau, 0.37, t))(ts) ** 2) / ts.size

    p = jnp.array([-1.3, 0.45])
    g = np.asarray(jax.grad(loss)(p))
    np.testing.assert_allclose(g, np.asarray(jax.grad(exact)(p)), rtol=1e-7)
    eps = 1e-5
    fd = [(loss(p + eps * e, 1e-12) - loss(p - eps * e, 1e-12)) / (2 * eps) for e in jnp.eye(2)]
    np.testing.assert_allclose(g, np.asarray(fd), rtol=1e-6)


def test_failures_are_flagged_not_hidden():
    f = forced(-1.0, 1.0, 0.5)
    few = solve_dde(f, jnp.ones(1), 0.3, 5.0, rtol=1e-10, atol=1e-12, max_steps=10, throw=False)
    assert int(few.result) & RESULTS.MAX_STEPS_REACHED
    blowup = solve_dde(lambda t, x, xd, a: x * xd, jnp.ones(1), 0.0, 2.0, throw=False)  # 1/(1-t)
    assert int(blowup.result) & RESULTS.DIVERGED
    assert 0.9 < float(blowup.divergence_time) <= 1.0 + 1e-6


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rtol=-1.0), "rtol"),
        (dict(atol=float("nan")), "atol"),
        (dict(rtol=0.0, atol=0.0), "both be 0"),
        (dict(max_steps=0), "max_steps"),
        (dict(saveat=jnp.array([0.0, 3.0])), "saveat"),
        (dict(method="rk4"), "fixed-step"),
    ],
)
def test_bad_adaptive_options_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_dde(lambda t, x, xd, a: -xd, jnp.ones(1), 0.5, 2.0, **kwargs)


def test_dense_output_between_steps_is_third_order_accurate():
    sol = solve_dde(lambda t, x, xd, a: -xd, jnp.ones(1), 1.0, 3.0, rtol=1e-9, atol=1e-11)
    ts = jnp.linspace(0.0, 3.0, 301)
    exact = np.array([pure_delay(-1.0, 1.0, float(t)) for t in ts])
    np.testing.assert_allclose(np.asarray(sol.dense.evaluate(ts)[:, 0]), exact, atol=1e-8)
    n = int(sol.num_steps)
    assert float(sol.ts[n]) == 3.0 and float(sol.ts[-1]) == 3.0  # padding repeats the end


def radau_method_of_steps(f, jac, y0, tau, breakpoints, samples, rtol, jumps=()):
    """scipy Radau from breakpoint to breakpoint (each interval at most tau long, so the delayed
    state always comes from intervals already solved); ``f(t, y, y_delayed)`` in numpy, which
    jumps in ``t`` at ``jumps`` (right-continuous): an interval ending on one sees its left
    limit."""
    from scipy.integrate import solve_ivp

    starts, pieces, y = [], [], np.asarray(y0, float)

    def history(s):
        if s <= 0.0:
            return np.asarray(y0, float)
        return pieces[np.searchsorted(starts, s, side="right") - 1](s)

    for a, b in zip(breakpoints[:-1], breakpoints[1:], strict=True):
        end = np.nextafter(b, -np.inf) if np.any(np.isclose(b, jumps, rtol=0, atol=1e-14)) else b
        r = solve_ivp(lambda s, yy, end=end: f(min(s, end), yy, history(s - tau)), (a, b), y,
                      method="Radau", rtol=rtol, atol=rtol * 1e-2, dense_output=True,
                      jac=lambda s, yy: jac(s, yy, history(s - tau)))  # fmt: skip
        starts.append(a)
        pieces.append(r.sol)
        y = r.y[:, -1]
    return np.stack([history(s) for s in samples])


@pytest.mark.slow
def test_paper_pd_loop_at_tight_tolerance_matches_scipy_radau():
    """The paper's PD loop (Kv = 0.5 N_v C_E, tau = 0.2 s) at rtol 1e-9: the step's echoes put
    over 3000 steps in one delay by t = 0.6 s, where the former ring buffer of the last 1024
    steps stopped with HISTORY_OVERFLOW (the solver reads every accepted step now)."""
    import jaxdelay as jd
    from jaxdelay.control import DelayedPD
    from jaxdelay.loop.closed_loop import rest_state
    from jaxdelay.paper.references import AMPLITUDE

    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    nvce = plant.motors.back_emf_gain()
    ref = jd.reference.JointStep(q0, q0 + jnp.asarray(AMPLITUDE), 0.1)
    loop = jd.ClosedLoop(plant, DelayedPD(5.0 * nvce, 0.5 * nvce), ref)
    y0 = rest_state(ref)
    tau, t1 = 0.2, 0.6
    samples = np.linspace(0.05, t1, 12)
    sol = solve_dde(loop, y0, tau, t1, rtol=1e-9, atol=1e-11, saveat=jnp.asarray(samples),
                    jump_times=ref.jump_times(), max_steps=8192)  # fmt: skip
    assert int(sol.result) == RESULTS.SUCCESSFUL
    f = jax.jit(lambda t, y, yd: loop(t, y, yd))
    jac = jax.jit(jax.jacfwd(lambda t, y, yd: loop(t, y, yd), argnums=1))
    breaks = np.unique(np.round(np.r_[np.arange(0.0, t1, tau), np.arange(0.1, t1, tau), t1], 12))
    truth = radau_method_of_steps(
        lambda t, y, yd: np.asarray(f(t, y, yd)), lambda t, y, yd: np.asarray(jac(t, y, yd)),
        y0, tau, breaks, samples, rtol=1e-11, jumps=(0.1,),
    )  # fmt: skip
    q = np.s_[:, 0:10:2]
    rel = np.abs(np.asarray(sol.xs)[q] - truth[q]) / np.asarray(AMPLITUDE)
    assert np.max(rel) < 1e-9, np.max(rel)  # measured 8e-12
