"""Tests of jaxdelay.solver against truths not produced by the solver.

Truths: the method-of-steps piecewise polynomial of x' = a x(t - tau) with constant
history, the exponential solution x = exp(lam t) (lam = W(a tau)/tau, Lambert W) with a
matching history, closed-form stability polynomials (tau = 0), closed-form
d x(T)/d tau, central finite differences, and scipy ``solve_ivp`` used as a
method-of-steps reference for a nonlinear DDE.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.special

from jaxdelay.solver import RESULTS, Solution, SolverFailedError, hermite, solve_dde

A = -1.0


def linear_delayed(t, x, xd, args):
    return A * xd


def scaled_delayed(t, x, xd, a):
    return a * xd


def method_of_steps(t, tau, a=A, terms=40):
    """Exact solution of x' = a x(t - tau), x = 1 for t <= 0 (piecewise polynomial)."""
    t = np.asarray(t, float)
    out = np.ones_like(t)
    for m in range(1, terms):
        s = np.maximum(t - (m - 1) * tau, 0.0)
        out = out + a**m * s**m / math.factorial(m)
    return out


def observed_order(dts, errs):
    """Least-squares slope of log(err) against log(dt)."""
    return float(np.polyfit(np.log(dts), np.log(errs), 1)[0])


def max_err(sol, truth):
    return float(np.max(np.abs(np.asarray(sol.xs) - truth(np.asarray(sol.ts)))))


# --------------------------------------------------------------------------------------
# interpolant
# --------------------------------------------------------------------------------------
def test_hermite_reproduces_cubics_and_extrapolates_them():
    p = np.polynomial.Polynomial([0.3, -1.2, 0.7, 2.0])
    dp = p.deriv()
    h, t0 = 0.25, 1.0
    x0, f0 = jnp.array([p(t0)]), jnp.array([dp(t0)])
    x1, f1 = jnp.array([p(t0 + h)]), jnp.array([dp(t0 + h)])
    for theta in [0.0, 0.3, 0.77, 1.0, 1.6, 2.0]:
        got = hermite(theta, x0, f0, x1, f1, h)[0]
        assert abs(got - p(t0 + theta * h)) < 1e-13


# --------------------------------------------------------------------------------------
# convergence orders
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "order"), [("rk4", 4.0), ("ros2", 2.0)])
def test_order_delay_on_grid(method, order):
    # tau = 1 on the grid: the breakpoints t = m tau are grid points, each step sees a
    # polynomial, so the full order of the stepper is observed.
    tau, t1 = 1.0, 6.0
    dts = [0.1, 0.05, 0.025]
    errs = [
        max_err(
            solve_dde(linear_delayed, jnp.ones(1), tau, t1, dt, method=method),
            lambda t: method_of_steps(t, tau)[:, None],
        )
        for dt in dts
    ]
    assert abs(observed_order(dts, errs) - order) < 0.1
    assert errs[-1] < (1e-9 if method == "rk4" else 1e-4)


@pytest.mark.parametrize("method", ["rk4", "ros2"])
def test_order_delay_off_grid_constant_history(method):
    # tau off the grid and x'(0-) = 0 != x'(0+) = a: the integrand a x(t - tau) has a
    # kink at t = tau inside a step, so any fixed-step method is O(h^2) there. Refining
    # by 3 keeps tau at mid-step (tau/h = 7.5, 22.5, 67.5), so the error constant is fixed.
    tau, t1 = 0.75, 3.0
    dts = [0.1, 0.1 / 3, 0.1 / 9]
    errs = [
        max_err(
            solve_dde(linear_delayed, jnp.ones(1), tau, t1, dt, method=method),
            lambda t: method_of_steps(t, tau)[:, None],
        )
        for dt in dts
    ]
    assert abs(observed_order(dts, errs) - 2.0) < 0.15


def exp_solution(a, tau):
    lam = float(np.real(scipy.special.lambertw(a * tau) / tau))
    return lam, (lambda t: jnp.exp(lam * t)[None])


@pytest.mark.parametrize(("method", "order"), [("rk4", 4.0), ("ros2", 2.0)])
def test_order_delay_off_grid_smooth_history(method, order):
    # history joins the exact solution exp(lam t) smoothly: no breakpoints, full order
    # although tau is off the grid (theta = 1/2 fixed by refining by 3).
    a, tau, t1 = 1.0, 0.75, 2.0
    lam, hist = exp_solution(a, tau)
    dts = [0.1, 0.1 / 3, 0.1 / 9]
    errs = [
        max_err(
            solve_dde(scaled_delayed, hist, tau, t1, dt, args=a, method=method),
            lambda t: np.exp(lam * t)[:, None],
        )
        for dt in dts
    ]
    assert abs(observed_order(dts, errs) - order) < 0.15


@pytest.mark.parametrize(("method", "order"), [("rk4", 4.0), ("ros2", 2.0)])
def test_order_delay_shorter_than_step(method, order):
    # 0 < tau < dt: the delayed point lies in the current step (extrapolated Hermite).
    # tau = 0.3 dt keeps the position in the step fixed; the exact solution changes
    # smoothly with tau (lam = W(a tau)/tau).
    a, t1 = 1.0, 2.0
    dts = [0.05, 0.025, 0.0125]
    errs = []
    for dt in dts:
        lam, hist = exp_solution(a, 0.3 * dt)
        sol = solve_dde(scaled_delayed, hist, 0.3 * dt, t1, dt, args=a, method=method)
        errs.append(max_err(sol, lambda t, lam=lam: np.exp(lam * t)[:, None]))
    assert abs(observed_order(dts, errs) - order) < 0.25
    assert math.log2(errs[-2] / errs[-1]) > order - 0.2


# --------------------------------------------------------------------------------------
# tau = 0 is exactly the ODE
# --------------------------------------------------------------------------------------
def stability_function(method, z):
    if method == "rk4":
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    g = 1 + 1 / math.sqrt(2)
    return (1 + (1 - 2 * g) * z + (g * g - 2 * g + 0.5) * z * z) / (1 - g * z) ** 2


@pytest.mark.parametrize("method", ["rk4", "ros2"])
def test_zero_delay_is_the_ode_stability_polynomial(method):
    # x' = lam x(t - 0): the solve must be the ODE method, x_k = R(h lam)^k exactly.
    lam, dt = -3.0, 0.1
    sol = solve_dde(scaled_delayed, jnp.ones(1), 0.0, 1.0, dt, args=lam, method=method)
    truth = stability_function(method, lam * dt) ** np.arange(11)
    np.testing.assert_allclose(np.asarray(sol.xs[:, 0]), truth, rtol=1e-14, atol=1e-15)


def test_zero_delay_nonlinear_matches_scipy_ode():
    # f(t, x, x) of a nonlinear f, against solve_ivp on the ODE x' = f(t, x, x)
    def vf(t, x, xd, args):
        return jnp.array([x[1] * xd[0], -jnp.sin(xd[0]) - 0.1 * x[1] + 0.2 * jnp.cos(t)])

    def ode(t, x):
        return [x[1] * x[0], -np.sin(x[0]) - 0.1 * x[1] + 0.2 * np.cos(t)]

    ref = scipy.integrate.solve_ivp(
        ode, (0.0, 2.0), [0.5, -0.3], rtol=1e-12, atol=1e-12, dense_output=True
    )
    sol = solve_dde(vf, jnp.array([0.5, -0.3]), 0.0, 2.0, 0.01)
    assert max_err(sol, lambda t: ref.sol(t).T) < 1e-9


# --------------------------------------------------------------------------------------
# nonlinear DDE against scipy method of steps
# --------------------------------------------------------------------------------------
def test_nonlinear_dde_matches_scipy_method_of_steps():
    tau, t1 = 0.6, 2.4  # 4 delay intervals

    def hist_np(t):
        return np.array([1.0 + 0.5 * t, np.cos(t)])

    def vf(t, x, xd, args):
        return jnp.array([-x[0] + 2.0 * jnp.tanh(xd[1]), -0.5 * x[1] - xd[0] ** 3 / 4])

    pieces = []

    def delayed(s):
        if s <= 0.0:
            return hist_np(s)
        for lo, hi, dense in pieces:
            if lo <= s <= hi:
                return dense(s)
        raise AssertionError(s)

    x = hist_np(0.0)
    for m in range(4):
        lo, hi = m * tau, (m + 1) * tau

        def rhs(t, y):
            xd = delayed(t - tau)
            return [-y[0] + 2.0 * np.tanh(xd[1]), -0.5 * y[1] - xd[0] ** 3 / 4]

        r = scipy.integrate.solve_ivp(
            rhs, (lo, hi), x, method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True
        )
        pieces.append((lo, hi, r.sol))
        x = r.y[:, -1]

    def truth(ts):
        return np.stack([delayed(t) for t in ts])

    def hist(t):
        return jnp.array([1.0 + 0.5 * t, jnp.cos(t)])

    # tau on the grid (dt = 0.01): breakpoints on grid points, O(h^4)
    sol = solve_dde(vf, hist, tau, t1, 0.01)
    assert max_err(sol, truth) < 1e-8
    sol = solve_dde(vf, hist, tau, t1, 0.01, method="ros2")
    assert max_err(sol, truth) < 2e-4


# --------------------------------------------------------------------------------------
# gradients
# --------------------------------------------------------------------------------------
T_GRAD = 1.5


def _x_at_t1(tau, a, method):
    sol = solve_dde(
        scaled_delayed, jnp.ones(1), tau, T_GRAD, 0.01, args=a, method=method, max_delay=1.5
    )
    return sol.xs[-1, 0]


_grad_x = jax.jit(jax.grad(_x_at_t1, argnums=(0, 1)), static_argnums=2)
_val_x = jax.jit(_x_at_t1, static_argnums=2)


@pytest.mark.parametrize("method", ["rk4", "ros2"])
def test_grad_tau_and_args_closed_form_and_finite_differences(method):
    # x' = a x(t - tau), x = 1 before 0; for tau < T < 2 tau:
    # x(T) = 1 + a T + a^2 (T - tau)^2 / 2, dx/dtau = -a^2 (T - tau), dx/da = T + a (T-tau)^2
    a, h, eps = -1.0, 0.01, 1e-6
    for tau in [0.937, 1.1234]:
        g_tau, g_a = (float(v) for v in _grad_x(tau, a, method))
        fd_tau = (_val_x(tau + eps, a, method) - _val_x(tau - eps, a, method)) / (2 * eps)
        fd_a = (_val_x(tau, a + eps, method) - _val_x(tau, a - eps, method)) / (2 * eps)
        assert abs(g_tau - float(fd_tau)) < 1e-7
        assert abs(g_a - float(fd_a)) < 1e-7
        exact_tau = -(a**2) * (T_GRAD - tau)
        exact_a = T_GRAD + a * (T_GRAD - tau) ** 2
        assert g_tau != 0.0
        # the kink of x(t - tau) at t = tau makes the tau-derivative O(h) accurate
        assert abs(g_tau - exact_tau) < a**2 * h
        assert abs(g_a - exact_a) < 2e-3


# --------------------------------------------------------------------------------------
# vmap / jit / status
# --------------------------------------------------------------------------------------
def test_vmap_over_many_delays_matches_closed_form():
    taus = jnp.linspace(0.8, 1.45, 200)

    @jax.jit
    def final_states(taus):
        return jax.vmap(
            lambda tau: solve_dde(linear_delayed, jnp.ones(1), tau, T_GRAD, 0.01, max_delay=1.5).xs[
                -1, 0
            ]
        )(taus)

    xs = np.asarray(final_states(taus))
    t = np.asarray(taus)
    exact = 1 + A * T_GRAD + A**2 * (T_GRAD - t) ** 2 / 2
    assert np.max(np.abs(xs - exact)) < 2e-5


def test_vmap_over_history_and_args():
    h0 = jnp.array([[1.0], [2.0], [-0.5]])
    a = jnp.array([-1.0, -0.5, 0.3])

    sols = jax.vmap(lambda h, a: solve_dde(scaled_delayed, h, 1.0, 1.8, 0.05, args=a))(h0, a)
    assert isinstance(sols, Solution)
    assert sols.xs.shape == (3, 37, 1)
    t = np.asarray(sols.ts[0])
    for i in range(3):
        exact = float(h0[i, 0]) * method_of_steps(t, 1.0, a=float(a[i]))
        np.testing.assert_allclose(np.asarray(sols.xs[i, :, 0]), exact, atol=1e-12)
    assert np.all(np.asarray(sols.result) == RESULTS.SUCCESSFUL)


def test_grid_and_solution_fields():
    sol = solve_dde(linear_delayed, jnp.ones(1), 0.5, 1.0, 0.3)  # N = ceil(1/0.3) = 4
    assert sol.ts.shape == (5,) and sol.xs.shape == (5, 1)
    np.testing.assert_allclose(np.asarray(sol.ts), np.linspace(0.0, 1.0, 5), atol=1e-15)
    assert sol.dt == 0.25
    assert int(sol.result) == 0 and float(sol.divergence_time) == math.inf
    assert sol.raise_if_failed() is sol


def test_checkpoint_segment_length_does_not_change_result():
    tau, t1, dt = 0.77, 2.0, 0.01
    ref = method_of_steps(np.linspace(0, t1, 201), tau)
    for every in [1, 7, 200]:
        sol = solve_dde(linear_delayed, jnp.ones(1), tau, t1, dt, checkpoint_every=every)
        assert np.max(np.abs(np.asarray(sol.xs[:, 0]) - ref)) < 1e-4


def _stiff_system():
    # x = V y with y1' = a y1(t - tau) (slow, delayed), y2' = -1e6 y2, y3' = -1e7 y3
    v = np.array([[1.0, 0.5, 0.2], [0.3, 1.0, 0.4], [0.1, 0.2, 1.0]])
    vi = np.linalg.inv(v)
    a0 = jnp.asarray(v @ np.diag([0.0, -1e6, -1e7]) @ vi)
    a1 = jnp.asarray(v @ np.diag([A, 0.0, 0.0]) @ vi)

    def vf(t, x, xd, args):
        return a0 @ x + a1 @ xd

    def truth(t):
        y = np.stack([method_of_steps(t, 1.0), np.exp(-1e6 * t), np.exp(-1e7 * t)], -1)
        return y @ v.T

    return vf, jnp.asarray(v @ np.ones(3)), truth


def test_stiff_ros2_bounded_and_accurate_rk4_reports_divergence():
    vf, x0, truth = _stiff_system()
    sol = solve_dde(vf, x0, 1.0, 3.0, 1e-3, method="ros2")
    assert int(sol.result) == RESULTS.SUCCESSFUL
    err = np.abs(np.asarray(sol.xs) - truth(np.asarray(sol.ts)))
    assert err.max() < 1e-3  # first step: R(-1e3) ~ 8e-4 of the fast transient
    assert err[5:].max() < 1e-5  # after it: the slow dynamics to O(h^2)

    bad = solve_dde(vf, x0, 1.0, 3.0, 1e-3, method="rk4", throw=False)
    assert int(bad.result) & RESULTS.DIVERGED
    t_div = float(bad.divergence_time)
    assert 0.0 < t_div < 3.0
    xs = np.asarray(bad.xs)
    k = int(round(t_div / 1e-3))
    assert np.all(np.isfinite(xs[:k])) and not np.all(np.isfinite(xs[k]))
    with pytest.raises(SolverFailedError, match="diverged"):
        bad.raise_if_failed()


def test_stiff_ros2_with_frozen_jacobian():
    """ROS2 as a W-method: a fixed Jacobian (here the exact one at t = 0, constant for this
    linear system) gives the same accuracy as the per-step Jacobian."""
    from jaxdelay.solver import ROS2

    vf, x0, truth = _stiff_system()
    J = jax.jacfwd(lambda x: vf(0.0, x, jnp.zeros_like(x), None))(x0)
    sol = solve_dde(vf, x0, 1.0, 3.0, 1e-3, method=ROS2(jacobian=J))
    exact = solve_dde(vf, x0, 1.0, 3.0, 1e-3, method="ros2")
    err = np.abs(np.asarray(sol.xs) - truth(np.asarray(sol.ts)))
    assert int(sol.result) == RESULTS.SUCCESSFUL and err[5:].max() < 1e-5
    np.testing.assert_allclose(sol.xs, exact.xs, rtol=1e-12, atol=1e-14)


def test_traced_delay_out_of_range_is_flagged_not_raised():
    @jax.jit
    def run(tau):
        return solve_dde(linear_delayed, jnp.ones(1), tau, 1.0, 0.1, max_delay=0.5)

    sol = run(0.7)
    assert int(sol.result) & RESULTS.DELAY_OUT_OF_RANGE
    assert float(sol.tau) == 0.5
    assert int(run(-0.1).result) & RESULTS.DELAY_OUT_OF_RANGE
    assert int(run(0.3).result) == RESULTS.SUCCESSFUL


def test_solution_is_an_equinox_pytree():
    sol = solve_dde(linear_delayed, jnp.ones(1), 0.5, 1.0, 0.1)
    assert isinstance(sol, eqx.Module)
    leaves = jax.tree_util.tree_leaves(sol)
    assert len(leaves) == 7  # ts, xs, result, divergence_time, tau, num_steps, num_rejected


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------
def _ok(**kw):
    base = dict(
        vector_field=linear_delayed, history=jnp.ones(1), tau=0.5, t1=1.0, dt=0.1, method="rk4"
    )
    base.update(kw)
    return base


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (_ok(tau=-0.1), "tau"),
        (_ok(dt=0.0), "dt"),
        (_ok(dt=-1e-3), "dt"),
        (_ok(t1=0.0), "t1"),
        (_ok(history=jnp.array([1.0, jnp.nan])), "history"),
        (_ok(history=lambda t: jnp.array([jnp.inf])), "history"),
        (_ok(history=jnp.ones((1, 1))), "history"),
        (_ok(history=lambda t: jnp.ones((2, 2))), "history"),
        (_ok(vector_field=lambda t, x, xd, a: jnp.ones(3)), "vector_field"),
        (_ok(method="euler"), "method"),
        (_ok(max_delay=0.2), "max_delay"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(kwargs, name):
    vf = kwargs.pop("vector_field")
    hist = kwargs.pop("history")
    tau = kwargs.pop("tau")
    t1 = kwargs.pop("t1")
    dt = kwargs.pop("dt")
    with pytest.raises(ValueError, match=name):
        solve_dde(vf, hist, tau, t1, dt, **kwargs)


def test_traced_tau_without_max_delay_is_a_clear_error():
    with pytest.raises(ValueError, match="max_delay"):
        jax.jit(lambda tau: solve_dde(linear_delayed, jnp.ones(1), tau, 1.0, 0.1).xs)(0.3)


# --------------------------------------------------------------------------------------
# memory of long reverse-mode runs
# --------------------------------------------------------------------------------------
def _long_loss(a, tau, n_steps, dt=1e-3, max_delay=0.5):
    def vf(t, x, xd, a):
        return -x + a * jnp.tanh(xd)

    sol = solve_dde(vf, jnp.ones(2), tau, n_steps * dt, dt, args=a, max_delay=max_delay)
    return jnp.sum(sol.xs[-1] ** 2)


def test_million_step_gradient_memory_is_bounded():
    # compile only: XLA's buffer assignment of grad over 1e6 RK4 steps (n = 2, delay
    # buffer 503 points). Without checkpointing the residuals alone are ~1e6 * 4 stages
    # vectors: 1.06 GB of temporaries (measured, checkpoint_every=N); segmented: 48 MB.
    grad = jax.jit(jax.grad(_long_loss, argnums=(0, 1)), static_argnums=2)
    mem = grad.lower(0.5, 0.3, 1_000_000).compile().memory_analysis()
    assert mem.temp_size_in_bytes < 150e6
    # a long history (tau = 1 at dt = 2e-5: 50 003-point buffer): with segments of sqrt(N)
    # steps the stored buffers alone were 7.8 GiB; sqrt(N M) segments balance the two terms
    long = jax.jit(jax.grad(_long_loss, argnums=(0, 1)), static_argnums=(2, 3, 4))
    mem = long.lower(0.5, 0.9, 1_000_000, 2e-5, 1.0).compile().memory_analysis()
    assert mem.temp_size_in_bytes < 1e9


@pytest.mark.slow
def test_million_step_gradient_runs():
    grad = jax.jit(jax.grad(_long_loss, argnums=(0, 1)), static_argnums=2)
    g = grad(0.9, 0.3, 1_000_000)
    assert all(np.isfinite(float(v)) for v in g)
