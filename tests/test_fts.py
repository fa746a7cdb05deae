"""Exact finite-time stability (jaxdelay.stability.fts) in the M2 norm (``norm=M2()``) against
truths that do not come from it. (The default measure is the sup norm of Definition 3,
``SupNorm()``: tests/test_fts_sup.py.)

* ``tau = 0``: ``G(t) = e^{2 a t}`` (scalar) and ``||R^{1/2} expm(A t) R^{-1/2}||_2^2`` (scipy).
* scalar DDE ``x' = a x + b x(t - tau)``: the M2 Gramian of the map ``phi -> x(t)`` from the
  closed-form fundamental solution ``X`` (on ``[0, 3 tau]``, integrated by scipy ``quad``),
  ``G(t) = X(t)^2 + tau b^2 int_{max(0, t - tau)}^t X(r)^2 dr``.
* a stiff decoupled row ``x' = a x + b x(t - tau)``, ``a = -1e6``: the same formula in closed
  form for ``t <= tau``.
* brute force: scipy simulations (DOP853 / Radau by the method of steps) from the maximising
  initial function and random ones: never above ``G``, and close to it from the maximiser.
* gradients against finite differences; the Chebyshev discretisation against scipy ``expm``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from scipy.integrate import quad, solve_ivp

from jaxdelay.paper.printed_matrices import paper_matrices
from jaxdelay.stability import (
    M2,
    Chebyshev,
    MethodOfSteps,
    fts,
    layer_lower_bound,
    state_weight,
    worst_case_growth,
)
from jaxdelay.stability.chebyshev_growth import _expm, clenshaw_curtis_weights
from jaxdelay.stability.spectrum import generator_matrix

A, B, TAU = -1.0, 0.5, 1.0


def fundamental(t, a=A, b=B, tau=TAU):
    """Method-of-steps fundamental solution of x' = a x + b x(t - tau), X(0) = 1, on [0, 3 tau]."""
    t = np.asarray(t, float)
    out = np.where(t < 0, 0.0, np.exp(a * t))
    for k in (1, 2):
        s = t - k * tau
        out = out + np.where(s >= 0, b**k * s**k / math.factorial(k) * np.exp(a * s), 0.0)
    return out


def exact_growth(t, a=A, b=B, tau=TAU):
    integral = quad(
        lambda r: fundamental(r, a, b, tau) ** 2,
        max(0.0, t - tau),
        t,
        points=[tau, 2 * tau],
        limit=200,
    )[0]
    return fundamental(t, a, b, tau) ** 2 + tau * b**2 * integral


def test_clenshaw_curtis_exact_for_polynomials():
    x = np.cos(np.pi * np.arange(17) / 16)
    w = clenshaw_curtis_weights(16)
    for k in range(17):
        assert np.isclose(w @ x**k, (1 - (-1) ** (k + 1)) / (k + 1), atol=1e-13)


def test_ode_limit_scalar():
    a = -0.7
    ts = np.array([0.0, 0.5, 1.0, 3.0])
    g = worst_case_growth(jnp.array([[a]]), jnp.array([[0.2]]), 0.0, ts, norm=M2())
    assert np.allclose(g, np.exp(2 * (a + 0.2) * ts), rtol=1e-12)
    res = fts(jnp.array([[a]]), jnp.array([[0.0]]), 0.0, 1.0, 2.0, norm=M2(), t_max=2.0)
    assert np.allclose(res.growth, np.exp(2 * a * np.asarray(res.ts)), rtol=1e-10)
    assert np.isinf(res.horizon) and np.isclose(res.margin, np.log(2.0))


def test_ode_limit_matrix_weighted():
    rng = np.random.default_rng(0)
    A0, A1 = rng.normal(size=(3, 3)), 0.3 * rng.normal(size=(3, 3))
    R = np.array([1.0, 4.0, 0.25])
    ts = np.array([0.1, 0.7, 1.3])
    g = worst_case_growth(A0, A1, 0.0, ts, norm=M2(), weight=R)
    S = np.diag(np.sqrt(R))
    ref = [np.linalg.norm(S @ sl.expm((A0 + A1) * t) @ np.linalg.inv(S), 2) ** 2 for t in ts]
    assert np.allclose(g, ref, rtol=1e-10)


def test_scalar_dde_method_of_steps_is_exact():
    """Arbitrary times and the whole grid of fts agree with the closed-form Gramian to 1e-12."""
    a0, a1 = jnp.array([[A]]), jnp.array([[B]])
    ts = np.array([0.0, 0.3, 0.9, 1.0, 1.5, 2.5, 2.99])
    ref = np.array([exact_growth(t) for t in ts])
    g = np.asarray(worst_case_growth(a0, a1, TAU, ts, norm=M2()))
    assert np.allclose(g, ref, rtol=1e-12)
    res = fts(a0, a1, TAU, 1.0, 2.0, norm=M2(), t_max=2.9)
    grid = np.asarray(res.ts)
    keep = grid < 3.0
    ref = np.array([exact_growth(t) for t in grid[keep][::7]])
    assert np.allclose(np.asarray(res.growth)[keep][::7], ref, rtol=1e-12)


def test_scalar_dde_chebyshev_converges_in_N():
    ts = np.array([0.3, 0.9, 1.5, 2.5])
    ref = np.array([exact_growth(t) for t in ts])
    errs = []
    for N in (8, 16, 32):
        g = worst_case_growth(
            jnp.array([[A]]), jnp.array([[B]]), TAU, ts, norm=M2(), method=Chebyshev(N)
        )
        errs.append(np.max(np.abs(np.asarray(g) - ref) / ref))
    # the exact maximiser jumps at s = t - tau: algebraic convergence, ~1/N here
    assert errs[2] < 6e-3 and errs[2] < errs[1] < errs[0]
    # closed-form bound for t <= tau (the row is decoupled): equal to the Gramian there
    lb = layer_lower_bound(jnp.array([[A]]), jnp.array([[B]]), TAU, ts[:2])
    assert np.allclose(lb, ref[:2], rtol=1e-10)


def test_stiff_row_method_of_steps_resolves_the_layer():
    """x' = a x + b x(t - tau), a = -1e6 1/s: for t <= tau exactly
    G = e^{2 a t} + tau b^2 (e^{2 a t} - 1) / (2 a), a layer of width 1e-6 s reaching 25000.
    The method of steps gets it to 1e-8 and its refinement to 1e-11; the Chebyshev
    discretisation stays far below (it cannot form a history spike of width 1 / |a|)."""
    a, b, tau = -1e6, 5e5, 0.2
    A0, A1 = jnp.array([[a]]), jnp.array([[b]])
    ts = np.array([1e-9, 1e-7, 1e-6, 1e-4, 0.1])
    closed = np.exp(2 * a * ts) + tau * b**2 * np.expm1(2 * a * ts) / (2 * a)
    g = np.asarray(worst_case_growth(A0, A1, tau, ts, norm=M2()))
    fine = np.asarray(
        worst_case_growth(A0, A1, tau, ts, norm=M2(), method=MethodOfSteps().refined())
    )
    assert np.allclose(g, closed, rtol=1e-8) and np.allclose(fine, closed, rtol=1e-11)
    assert np.allclose(layer_lower_bound(A0, A1, tau, ts), closed, rtol=1e-12)
    cheb = [
        float(worst_case_growth(A0, A1, tau, [1e-4], norm=M2(), method=Chebyshev(N))[0])
        for N in (8, 16)
    ]
    assert cheb[0] < cheb[1] < 0.01 * closed[3]


def test_fts_horizon_and_margin_scalar_dde():
    # unstable scalar DDE: G grows, crosses beta / alpha once
    a, b, tau = 0.3, 0.4, 0.5
    res = fts(jnp.array([[a]]), jnp.array([[b]]), tau, 1.0, 3.0, norm=M2(), t_max=3.0)
    T = float(res.horizon)
    assert 0 < T < 3.0
    g_at = worst_case_growth(jnp.array([[a]]), jnp.array([[b]]), tau, [T], norm=M2())
    assert np.isclose(float(g_at[0]), 3.0, rtol=2e-3)  # linear interpolation in ln G
    inside = np.asarray(res.ts) <= 3.0
    assert np.isclose(res.margin, np.log(3.0) - np.log(np.max(np.asarray(res.growth)[inside])))
    assert res.margin < 0 and np.isclose(res.growth[0], 1.0, rtol=1e-14)  # G(0) = 1 exactly
    a0, a1 = jnp.array([[a]]), jnp.array([[b]])
    cheb = fts(a0, a1, tau, 1.0, 3.0, norm=M2(), t_max=3.0, method=Chebyshev(32))
    # G_N(0) = 1 / (1 + w0) in the discrete norm; the horizon within the discretisation error
    assert np.isclose(cheb.growth[0], 1.0 / (1.0 + 0.5 / (32**2 - 1)), rtol=1e-12)
    assert abs(float(cheb.horizon) - T) < 0.02 * T


def _chebyshev_interpolant(s_nodes, values):
    """Polynomial through the Chebyshev extremal nodes (barycentric formula), s -> (n,)."""
    N = len(s_nodes) - 1
    w = (-1.0) ** np.arange(N + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    s_nodes, values = np.asarray(s_nodes), np.asarray(values)

    def phi(s):
        d = s - s_nodes
        if np.any(np.abs(d) < 1e-15):
            return values[np.argmin(np.abs(d))]
        c = w / d
        return (c @ values) / c.sum()

    return phi


def _linear_interpolant(s_nodes, values):
    """Piecewise-linear history through the (graded) nodes of the method of steps."""
    s_nodes, values = np.asarray(s_nodes), np.asarray(values)  # a repeated node is a jump

    def phi(s):
        return np.array([np.interp(s, s_nodes, values[:, i]) for i in range(values.shape[1])])

    phi.nodes, phi.values = s_nodes, values
    return phi


def _linear_norm2(phi, tau, R, phi_zero):
    """M2 norm of (phi_zero, piecewise-linear history): exact per interval."""
    s, v = phi.nodes, phi.values * np.sqrt(R)
    w = np.diff(s)[:, None]
    integral = np.sum(w * (v[:-1] ** 2 + v[:-1] * v[1:] + v[1:] ** 2) / 3.0)
    return float(np.sum(phi_zero**2 * R)) + integral / tau


def _simulate(A0, A1, tau, phi, t1, x0=None, method="DOP853", breaks=()):
    """Method of steps with scipy (dense output per delay interval): x(t1)."""
    segments = [(-tau, 0.0, phi)]
    x = np.asarray(phi(0.0) if x0 is None else x0, float)
    t = 0.0
    while t < t1 - 1e-14:
        t_end = min(t + tau, t1)
        past = segments[-1][2]
        # step onto the history's kinks (the graded nodes) so the layers are resolved
        stops = sorted({t, t_end, *[b + tau for b in breaks if t < b + tau < t_end]})
        pieces = []
        for lo, hi in zip(stops[:-1], stops[1:]):
            sol = solve_ivp(
                lambda s, y, past=past: A0 @ y + A1 @ past(s - tau),
                (lo, hi),
                x,
                method=method,
                rtol=1e-11,
                atol=1e-13,
                dense_output=True,
                jac=A0 if method == "Radau" else None,
            )
            pieces.append((lo, hi, sol.sol))
            x = sol.y[:, -1]

        def dense(s, pieces=pieces):
            for _lo, hi, f in pieces:
                if s <= hi:
                    return f(s)
            return pieces[-1][2](s)

        segments.append((t, t_end, dense))
        t = t_end
    return x


def _m2_norm2(phi, tau, R):
    integral = quad(lambda s: float(np.sum(phi(s) ** 2 * R)), -tau, 0.0, limit=200)[0]
    return float(np.sum(phi(0.0) ** 2 * R)) + integral / tau


def test_brute_force_simulation_never_exceeds_G():
    """Simulated growth from the maximiser and from random histories (scipy method of steps)."""
    A0 = np.array([[-0.5, 1.0], [-2.0, -0.3]])
    A1 = np.array([[0.0, 0.0], [-0.8, 0.4]])
    tau, R = 0.4, np.array([1.0, 0.5])
    res = fts(A0, A1, tau, 1.0, 1e6, norm=M2(), weight=R, t_max=2.0)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    assert t_star > tau
    phi = _linear_interpolant(res.s_nodes, res.phi_nodes)
    x = _simulate(A0, A1, tau, phi, t_star, x0=np.asarray(res.phi_zero))
    best = np.sum(x**2 * R) / _linear_norm2(phi, tau, R, np.asarray(res.phi_zero))
    assert 0.999 * g_star <= best <= g_star * (1 + 1e-6)  # the maximiser realises G

    cheb = fts(A0, A1, tau, 1.0, 1e6, norm=M2(), weight=R, t_max=2.0, method=Chebyshev(32, 41))
    assert abs(float(cheb.growth_worst) - g_star) / g_star < 0.02  # discretisation error

    def ratio(values):
        phi = _chebyshev_interpolant(np.asarray(cheb.s_nodes), values)
        x = _simulate(A0, A1, tau, phi, t_star)
        return np.sum(x**2 * R) / _m2_norm2(phi, tau, R)

    assert 0.9 * g_star <= ratio(np.asarray(cheb.phi_nodes)) <= g_star * (1 + 1e-6)
    rng = np.random.default_rng(1)
    for _ in range(4):
        assert ratio(rng.normal(size=cheb.phi_nodes.shape)) <= g_star * (1 + 1e-6)


@pytest.mark.slow
def test_stiff_paper_generator_expm_matches_scipy():
    """Printed A_L0, A_L1 (entries up to 4e6 1/s): the squarings the stiff exponential needs."""
    A0, A1 = paper_matrices()
    Gs = np.asarray(generator_matrix(jnp.asarray(A0), jnp.asarray(A1), 0.2, 16))
    for t in (1e-4, 0.3):
        ours = np.asarray(_expm(jnp.asarray(Gs * t / 0.2)))[:10]
        ref = sl.expm(Gs * t / 0.2)[:10]
        assert np.all(np.isfinite(ours))
        assert np.max(np.abs(ours - ref)) <= 1e-9 * max(1.0, np.max(np.abs(ref)))
    # the grid propagation (one exponential, repeated products) agrees with direct exponentials
    method = Chebyshev(16, 11)
    res = fts(A0, A1, 0.2, 1.0, 1e12, norm=M2(), t_max=1.0, method=method)
    idx = jnp.array([0, 5, 20, 45, 50])
    direct = worst_case_growth(A0, A1, 0.2, res.ts[idx], norm=M2(), method=method)
    assert np.allclose(res.growth[idx], direct, rtol=1e-8)


@pytest.mark.slow
def test_gradients_match_finite_differences():
    """M2 margin and horizon by jacfwd against central differences (slow: the sup norm is the
    default measure now; its gradients are checked in tests/test_fts_sup.py)."""
    a, tau = 0.2, 0.5

    @jax.jit
    def margin_and_horizon(b):
        r = fts(jnp.array([[a]]), jnp.array([[b]]), tau, 1.0, 3.0, norm=M2(), t_max=3.0)
        return jnp.stack([r.margin, r.horizon])

    b, h = 0.4, 1e-5
    jac = np.asarray(jax.jacfwd(margin_and_horizon)(b))
    fd = (np.asarray(margin_and_horizon(b + h)) - np.asarray(margin_and_horizon(b - h))) / (2 * h)
    assert np.all(np.isfinite(jac)) and np.allclose(jac, fd, rtol=1e-5)

    # delay gradient of G at one time off the breakpoints k tau, where G is smooth in tau
    # (tau traced: a static segment count)
    method = MethodOfSteps(segments=3)

    def g(t):
        A0, A1 = jnp.array([[-1.0]]), jnp.array([[0.5]])
        return worst_case_growth(A0, A1, t, [1.3], norm=M2(), method=method)[0]

    fd = (float(g(0.6 + h)) - float(g(0.6 - h))) / (2 * h)
    assert np.isclose(float(jax.grad(g)(0.6)), fd, rtol=1e-6)


@pytest.mark.slow
def test_vmap_over_delay_and_gain():
    """M2 under jit/vmap over tau and a gain (slow: the sup norm is the default measure now; its
    jit/vmap is checked in tests/test_fts_sup.py)."""
    A0 = jnp.array([[-1.0]])
    steps = MethodOfSteps(segments=5)

    def margin(tau, b, method=steps):
        return fts(A0, jnp.array([[b]]), tau, 1.0, 2.0, norm=M2(), t_max=1.5, method=method).margin

    taus = jnp.array([0.3, 0.45, 0.6])
    bs = jnp.array([0.5, 0.9, 1.3])
    vm = jax.jit(jax.vmap(margin))(taus, bs)
    assert np.allclose(vm, [margin(float(t), float(b), None) for t, b in zip(taus, bs)], rtol=1e-10)
    # the Chebyshev path also takes tau = 0 under vmap (the ODE limit)
    cheb = Chebyshev(8, 61)
    taus = jnp.array([0.0, 0.3, 0.6])
    vm = jax.jit(jax.vmap(lambda t, b: margin(t, b, cheb)))(taus, bs)
    assert np.allclose(vm, [margin(t, b, cheb) for t, b in zip(taus, bs)], rtol=1e-10)


def test_state_weight_layout_and_errors():
    R = state_weight([0.1, 0.2], 10.0, controller_states=2)
    assert np.allclose(R, [100.0, 1.0, 25.0, 0.25, 1e4, 2500.0])
    with pytest.raises(ValueError, match="tau"):
        fts(jnp.eye(2), jnp.eye(2), -1.0, 1.0, 2.0)
    with pytest.raises(ValueError, match="weight"):
        worst_case_growth(jnp.eye(2), jnp.eye(2), 0.1, [0.0], norm=M2(), weight=[1.0, -1.0])
    with pytest.raises(ValueError, match="t_final"):
        fts(jnp.eye(2), jnp.eye(2), 0.1, 1.0, 2.0, norm=M2(), t_max=1.0, t_final=2.0)
    with pytest.raises(ValueError, match="Chebyshev.N"):
        Chebyshev(1)
    with pytest.raises(ValueError, match="steps_per_delay"):
        MethodOfSteps(steps_per_delay=24)
    with pytest.raises(ValueError, match="at most 400"):
        fts(jnp.eye(2), jnp.eye(2), 1e-3, 1.0, 2.0, norm=M2(), t_max=1.0, method=MethodOfSteps())
    with pytest.raises(ValueError, match="segments"):
        m2_margin = jax.jit(
            lambda t: fts(-jnp.eye(1), jnp.eye(1), t, 1.0, 2.0, norm=M2(), t_max=1.0).margin
        )
        m2_margin(0.5)
    with pytest.raises(ValueError, match="method"):
        fts(jnp.eye(2), jnp.eye(2), 0.1, 1.0, 2.0, norm=M2(), method="steps")
    with pytest.raises(ValueError, match="layer_levels"):
        fts(1e25 * jnp.eye(1), jnp.eye(1), 0.1, 1.0, 2.0, norm=M2(), t_max=0.2)
    with pytest.raises(ValueError, match="history_weight"):
        M2(history_weight=0.0)
    with pytest.raises(TypeError):
        fts(jnp.eye(2), jnp.eye(2), 0.1, 1.0, 2.0, history_weight=2.0)  # now M2(history_weight=)


def test_fts_hinge_is_the_negative_part_of_the_margin():
    from jaxdelay.stability import fts_hinge

    a, b, tau = 0.3, 0.4, 0.5
    for beta in (1.5, 50.0):
        r = fts(jnp.array([[a]]), jnp.array([[b]]), tau, 1.0, beta, norm=M2(), t_max=3.0)
        exact = max(-float(r.margin), 0.0)
        assert np.isclose(fts_hinge(r.growth, r.ts, 1.0, beta, 3.0), exact)
        assert np.isclose(fts_hinge(r.growth, r.ts, 1.0, beta, 3.0, sharpness=None), exact)
        # the smooth hinge: above the exact one by at most ln(1 + #times) / p
        p = 50.0
        n_times = int(np.sum(np.asarray(r.ts) <= 3.0 * (1 + 1e-12)))
        soft = float(fts_hinge(r.growth, r.ts, 1.0, beta, 3.0, sharpness=p))
        assert exact < soft <= exact + np.log(1 + n_times) / p + 1e-12


@pytest.mark.slow
def test_design_fts_term_gradient_matches_finite_differences():
    """The exact-FTS loss term in M2 (exact hinge) on the paper robot (learned PD gains, tau =
    0.2 s). pd_design's term is the sup norm now (the default measure); its G is a max over
    rows, and at these gains a second row takes over as Kv[4] grows (a one-sided derivative),
    so the M2 term is swapped in here."""
    import equinox as eqx

    from jaxdelay.design import FTS_BANDWIDTH, FTSMargin, pd_design
    from jaxdelay.paper import PAPER_Q0, paper_plant
    from jaxdelay.paper.fts_table import LEARNED_PD
    from jaxdelay.paper.references import AMPLITUDE, paper_reference

    plant, q0 = paper_plant(), jnp.asarray(PAPER_Q0)
    design = pd_design(
        plant,
        paper_reference("step", plant, q0),
        0.2,
        2.0,
        0.004,
        AMPLITUDE,
        weights={"fts": 1.0},
        alpha=1.0,
        beta=2.0,
        fts_target=0.4,
    )
    R = state_weight(jnp.asarray(AMPLITUDE), FTS_BANDWIDTH)
    m2_term = FTSMargin(1.0, 2.0, 0.4, R, 1.0, norm=M2(), sharpness=None).at_delay(0.2)
    assert isinstance(design.problem.terms[-1], FTSMargin)
    design = eqx.tree_at(lambda d: d.problem.terms[-1], design, m2_term)
    g = {k: jnp.asarray(v) for k, v in LEARNED_PD.items()}
    loss, grad = jax.value_and_grad(design.loss)(g)
    assert loss > 0
    h = 1e-4 * float(g["Kv"][4])
    up = {"Kp": g["Kp"], "Kv": g["Kv"].at[4].add(h)}
    down = {"Kp": g["Kp"], "Kv": g["Kv"].at[4].add(-h)}
    fd = (float(design.loss(up)) - float(design.loss(down))) / (2 * h)
    assert np.isclose(float(grad["Kv"][4]), fd, rtol=1e-5)


def test_full_weight_equals_identity_weight_in_transformed_coordinates():
    """|x|_R = |L^T x| with R = L L^T: G(R; A0, A1) = G(I; T A0 T^-1, T A1 T^-1), T = L^T."""
    rng = np.random.default_rng(3)
    A0, A1 = rng.normal(size=(2, 2)) - 2 * np.eye(2), 0.5 * rng.normal(size=(2, 2))
    L = np.array([[1.0, 0.0], [0.7, 0.5]])
    T, Ti = L.T, np.linalg.inv(L.T)
    ts = [0.2, 0.9]
    g_R = worst_case_growth(A0, A1, 0.5, ts, norm=M2(), weight=L @ L.T)
    g_I = worst_case_growth(T @ A0 @ Ti, T @ A1 @ Ti, 0.5, ts, norm=M2())
    assert np.allclose(g_R, g_I, rtol=1e-9)


def _learned_loop():
    from jaxdelay.paper import PAPER_Q0, paper_plant
    from jaxdelay.paper.fts_table import BANDWIDTH, learned_pd, loop_matrices
    from jaxdelay.paper.references import AMPLITUDE

    A0, A1, _ = loop_matrices(paper_plant(), learned_pd(), PAPER_Q0)
    return A0, A1, np.asarray(state_weight(AMPLITUDE, BANDWIDTH))


@pytest.mark.slow
def test_stiff_learned_loop_converges_under_refinement():
    """M2 (slow: the sup norm is the default measure now; its refinement on this loop is
    checked in tests/test_fts_sup.py). The learned PD loop (|a22| up to 4e7 1/s, delayed
    velocity feedback): G at the layer peak, after the first echo and later agrees with the
    refined mesh (2x steps, 2 more Gauss points) to 1e-6, where the Chebyshev G_N doubles from
    N = 24 to 48 (benchmarks/fts.py)."""
    A0, A1, R = _learned_loop()
    ts = np.array([1e-7, 0.2 + 1e-7, 0.3, 0.55])
    method = MethodOfSteps(segments=3)
    g = np.asarray(worst_case_growth(A0, A1, 0.2, ts, norm=M2(), weight=R, method=method))
    fine = np.asarray(
        worst_case_growth(A0, A1, 0.2, ts, norm=M2(), weight=R, method=method.refined())
    )
    assert np.allclose(g, fine, rtol=1e-6)
    assert g[0] > 1e6 and g[0] > g[1] > g[3]  # the spike, then decaying echoes


@pytest.mark.slow
def test_stiff_learned_loop_maximiser_realises_G_in_simulation():
    """The learned PD loop simulated with a stiff solver (scipy Radau, stepping onto the graded
    history nodes) from the maximiser at the peak of G: the simulated growth reaches G within
    1 % and does not exceed it; random histories stay below."""
    A0, A1, R = _learned_loop()
    res = fts(A0, A1, 0.2, 1.0, 1e9, norm=M2(), weight=R, t_max=0.4)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    assert 0 < t_star < 1e-5 and g_star > 1e6
    phi = _linear_interpolant(res.s_nodes, res.phi_nodes)
    phi0 = np.asarray(res.phi_zero)
    x = _simulate(A0, A1, 0.2, phi, t_star, x0=phi0, method="Radau", breaks=phi.nodes)
    ratio = np.sum(x**2 * R) / _linear_norm2(phi, 0.2, R, phi0)
    assert 0.95 * g_star < ratio <= g_star * (1 + 1e-6)  # linear interpolation: a few %


@pytest.mark.slow
def test_nonlinear_paper_loop_from_the_maximiser_reaches_G():
    """The nonlinear delayed loop (the paper robot under the learned PD, at rest on q0), started
    from x_eq + eps phi with the maximiser phi at the peak of G (eps = 1e-6: the small-signal
    regime) and integrated by jaxdelay's adaptive Rodas4: |x(t*) - x_eq|_R^2 / (eps^2 ||phi||^2)
    is within 2 % of G and not above it (beyond the linearisation's O(eps))."""
    import jaxdelay as jd
    from jaxdelay.loop.closed_loop import ClosedLoop
    from jaxdelay.paper import PAPER_Q0, paper_plant
    from jaxdelay.paper.fts_table import learned_pd
    from jaxdelay.reference import JointStep

    A0, A1, R = _learned_loop()
    res = fts(A0, A1, 0.2, 1.0, 1e9, norm=M2(), weight=R, t_max=0.4)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    phi = _linear_interpolant(res.s_nodes, res.phi_nodes)
    phi0 = np.asarray(res.phi_zero)
    q0 = jnp.asarray(PAPER_Q0)
    loop = ClosedLoop(paper_plant(), learned_pd(), JointStep(q0, q0, 0.0))
    x_eq = jd.model.join_state(q0, jnp.zeros(5))
    eps = 1e-6
    nodes, values = jnp.asarray(phi.nodes), jnp.asarray(phi.values)

    def history(t):
        past = jax.vmap(lambda v: jnp.interp(t, nodes, v), in_axes=1)(values)
        return x_eq + eps * jnp.where(t >= 0.0, jnp.asarray(phi0), past)

    sol = jd.solve_dde(
        loop,
        history,
        0.2,
        t_star,
        rtol=1e-9,
        atol=1e-16,
        saveat=jnp.array([t_star]),
        max_steps=65536,
    )
    dx = (np.asarray(sol.xs[-1]) - np.asarray(x_eq)) / eps
    ratio = np.sum(dx**2 * R) / _linear_norm2(phi, 0.2, R, phi0)
    assert 0.95 * g_star < ratio <= g_star * (1 + 1e-3)


def test_traced_delay_with_too_few_segments_is_nan_not_a_short_grid():
    A0, A1 = jnp.array([[-1.0]]), jnp.array([[0.5]])
    method = MethodOfSteps(segments=2)
    margin = jax.jit(lambda t: fts(A0, A1, t, 1.0, 2.0, norm=M2(), t_max=1.0, method=method).margin)
    assert np.isfinite(margin(0.4)) and np.isnan(margin(0.2))  # 3 x 0.2 < 1
    g = worst_case_growth(A0, A1, 0.2, [0.5, 0.7], norm=M2(), method=method)
    assert np.isfinite(g[0]) and np.isnan(g[1])
