"""Sup-norm finite-time stability (``norm=SupNorm()``, the default of jaxdelay.stability.fts; the
paper's Definition 3) against truths that do not come from the code under test.

``G(t) = max_i [sum_j |(W X(t) W^-1)_ij| + int_{max(0, t - tau)}^t sum_j |(W X(u) A1 W^-1)_ij| du]``
with the fundamental matrix ``X`` and ``W = diag(sqrt(R))``.

* scalar DDE ``x' = a x + b x(t - tau)``: ``X`` in closed form (the method of steps' sum),
  the integral of ``|X|`` by scipy ``quad`` split at ``k tau`` and the zeros of ``X``;
* stiff decoupled rows (``a = -1e6 1/s``): ``G`` in closed form for ``t < tau``, beside M2's;
  the polished horizon against the closed-form crossing;
* a 3x3 coupled, weighted system: ``X`` by the stacked-segment exponential (scipy ``expm``),
  the integral by ``quad`` split at the entries' sign changes;
* brute force: scipy Radau simulations (method of steps) from the returned maximiser (its
  switches smoothed) reach ``G``, and from random histories in the box never exceed it; (slow)
  the same on the stiff learned paper loop, and the nonlinear loop by jaxdelay's solver;
* gradients against central differences; jit/vmap against unbatched calls; refinement.
"""

import bisect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from jaxdelay.stability import (
    M2,
    MethodOfSteps,
    RadauSteps,
    SupNorm,
    fts,
    state_weight,
    worst_case_growth,
)

# --------------------------------------------------------------------------- references


def scalar_fundamental(t, a, b, tau):
    """X(t) of x' = a x + b x(t - tau): sum_m b^m (t - m tau)^m e^{a (t - m tau)} / m!."""
    t = float(t)
    if t < 0:
        return 0.0
    out = 0.0
    for m in range(int(np.floor(t / tau)) + 1):
        s = t - m * tau
        out += b**m * s**m * math.exp(a * s) / math.factorial(m)
    return out


def sign_changes(f, lo, hi, samples, values=None):
    """Zeros of the scalar function ``f`` on ``[lo, hi]``: bracketed on ``samples`` equispaced
    points (``values``: f there, if known), then brentq."""
    us = np.linspace(lo, hi, samples)
    v = np.array([f(u) for u in us]) if values is None else values
    return [
        brentq(f, us[q], us[q + 1], xtol=1e-15, rtol=1e-15)
        for q in np.nonzero(v[:-1] * v[1:] < 0)[0]
    ]


def integral_abs(f, lo, hi, points):
    """int_lo^hi f by quad on the pieces between ``points`` (f smooth on each)."""
    pts = sorted({lo, hi, *[p for p in points if lo < p < hi]})
    return sum(
        quad(f, p, q, epsabs=0.0, epsrel=1e-12, limit=200)[0] for p, q in zip(pts[:-1], pts[1:])
    )


def scalar_sup_growth(t, a, b, tau, zeros):
    """G(t) = |X(t)| + |b| int_{max(0, t - tau)}^t |X(u)| du."""
    lo = max(0.0, t - tau)
    kinks = [k * tau for k in range(int(t / tau) + 2)] + list(zeros)
    integral = integral_abs(lambda u: abs(scalar_fundamental(u, a, b, tau)), lo, t, kinks)
    return abs(scalar_fundamental(t, a, b, tau)) + abs(b) * integral


def stacked_fundamental(A0, A1, tau, K):
    """X on [0, K tau] by the method of steps on the stacked segments: Z = (X_0, ..., X_k) with
    X_m(s) = X(m tau + s) solves Z' = M Z, M = I (x) A0 + shift (x) A1 (block lower bidiagonal),
    Z(0) = (I, X(tau), ..., X(k tau)): X(k tau + s) is the last block of expm(M s) Z(0)."""
    n = A0.shape[0]
    ladders = [np.kron(np.eye(k + 1), A0) + np.kron(np.eye(k + 1, k=-1), A1) for k in range(K)]
    starts = [np.eye(n)]
    for k in range(K):
        starts.append((sl.expm(ladders[k] * tau) @ np.vstack(starts[: k + 1]))[-n:])

    def X(t):
        if t < 0:
            return np.zeros((n, n))
        k = min(int(np.floor(t / tau)), K - 1)
        return (sl.expm(ladders[k] * (t - k * tau)) @ np.vstack(starts[: k + 1]))[-n:]

    return X


def matrix_sup_growth(X, A1, tau, R, t, samples=801):
    """G(t) from a fundamental matrix X(t) (weight R diagonal); the integral of each row's
    sum_j |Y_ij| by quad, split at k tau and at the sign changes of every entry Y_ij."""
    w = np.sqrt(np.asarray(R, float))
    W, W_inv = np.diag(w), np.diag(1.0 / w)
    n = A1.shape[0]

    def Y(u):
        return W @ X(u) @ A1 @ W_inv

    lo = max(0.0, t - tau)
    kinks = [k * tau for k in range(int(t / tau) + 2)]
    Ys = np.array([Y(u) for u in np.linspace(lo, t, samples)])
    rows, n_zeros = [], 0
    for i in range(n):
        zeros = []
        for j in range(n):
            f = lambda u, i=i, j=j: Y(u)[i, j]  # noqa: E731
            zeros += sign_changes(f, lo, t, samples, Ys[:, i, j])
        n_zeros += len(zeros)
        integral = integral_abs(lambda u, i=i: np.abs(Y(u)[i]).sum(), lo, t, kinks + zeros)
        rows.append(np.abs(W @ X(t) @ W_inv)[i].sum() + integral)
    return max(rows), n_zeros


def simulate(A0, A1, tau, phi, x0, t_end, t_out, breaks=(), rtol=1e-10, atol=1e-14):
    """x at ``t_out`` (ascending, in [0, t_end]) of x' = A0 x + A1 x(t - tau), x = phi on
    [-tau, 0), x(0) = x0: scipy Radau by the method of steps, stepping onto every k tau and onto
    the history's breakpoints + k tau; the delayed state from the dense output."""
    A0, A1 = np.asarray(A0, float), np.asarray(A1, float)
    K = int(np.ceil(t_end / tau - 1e-12))
    stops = {0.0, float(t_end)} | {k * tau for k in range(1, K) if k * tau < t_end}
    stops |= {b + k * tau for b in breaks for k in range(1, K + 2) if 0.0 < b + k * tau < t_end}
    stops = sorted(stops)
    starts, denses = [], []

    def past(t):
        if t <= 0.0:  # the history's left limit at 0 (a piece ending at tau)
            return phi(t)
        i = max(bisect.bisect_right(starts, t) - 1, 0)
        return denses[i](t - starts[i])

    x = np.asarray(x0, float)
    for lo, hi in zip(stops[:-1], stops[1:]):
        # in local time from 0: scipy refuses a last step below 10 ulp of t (at t ~ 0.2 a
        # remainder of 1e-21 s), which a piece's own clock does not meet
        sol = solve_ivp(
            lambda s, y, lo=lo: A0 @ y + A1 @ past(lo + s - tau),
            (0.0, hi - lo),
            x,
            method="Radau",
            rtol=rtol,
            atol=atol,
            jac=A0,
            dense_output=True,
        )
        assert sol.success or sol.t[-1] >= (hi - lo) * (1 - 1e-12), (lo, hi, sol.message)
        starts.append(lo)
        denses.append(sol.sol)
        x = sol.y[:, -1]
    return np.array(
        [np.asarray(x0, float) if t == 0 else x if t == t_end else past(t) for t in t_out]
    )


def box_norm(v, w):
    """|v|_W = max_i w_i |v_i| (rows of v: one vector each)."""
    return np.max(w * np.abs(v), axis=-1)


def bang_bang(res, tau, w):
    """The returned maximiser's history as pieces: breakpoints ``E`` (``(J + 1,)``, from -tau to
    0) and the constant value on each ``(E_k, E_k+1)`` (``(J, n)``, merged where equal).

    Checks the documented structure on the way: ``s_nodes`` ascend (to rounding), nodes at
    distinct times carry equal values (piecewise constant: a jump only at a repeated time)."""
    s, p = np.asarray(res.s_nodes), np.asarray(res.phi_nodes)
    assert s[0] == pytest.approx(-tau, abs=1e-15) and s[-1] == 0.0
    assert np.all(np.diff(s) >= -1e-14 * tau)
    tol = 1e-12 * tau
    edges, values = [s[0]], []
    for i in range(1, len(s)):
        if s[i] - edges[-1] > tol:
            assert np.array_equal(p[i - 1], p[i]), (s[i - 1], s[i])  # no ramps
            values.append(p[i - 1])
            edges.append(s[i])
    edges[-1] = 0.0
    E, V = [edges[0]], [values[0]]
    for e, v in zip(edges[1:-1], values[1:]):
        if not np.array_equal(v, V[-1]):
            E.append(e)
            V.append(v)
    E.append(0.0)
    return np.array(E), np.array(V)


def smoothed(E, V, phi0, eps):
    """Continuous version of the bang-bang history: a linear ramp of width ``eps`` (or a third of
    a shorter neighbouring piece) at every switch, and on ``[-eps, 0]`` onto ``phi(0) = phi0``.
    Nodes strictly ascending; values convex combinations of the pieces' (inside the box)."""
    nodes, values = [E[0]], [V[0]]
    for k in range(1, len(E) - 1):
        h = min(eps / 2, (E[k] - E[k - 1]) / 3, (E[k + 1] - E[k]) / 3)
        nodes += [E[k] - h, E[k] + h]
        values += [V[k - 1], V[k]]
    h = min(eps, (E[-1] - E[-2]) / 3)
    nodes += [-h, 0.0]
    values += [V[-1], phi0]
    nodes, values = np.array(nodes), np.array(values)
    assert np.all(np.diff(nodes) > 0)
    return nodes, values


def interpolant(nodes, values):
    return lambda s: np.array([np.interp(s, nodes, values[:, i]) for i in range(values.shape[1])])


def random_step_history(rng, tau, w, pieces):
    """Piecewise constant with random values in the box [-1, 1] / w, and a random phi(0)."""
    n = w.size
    breaks = np.sort(rng.uniform(-tau, 0.0, pieces - 1))
    vals = rng.uniform(-1.0, 1.0, (pieces, n)) / w

    def phi(s):
        return vals[np.searchsorted(breaks, s, side="right")]

    return phi, rng.uniform(-1.0, 1.0, n) / w, breaks


def random_smooth_history(rng, tau, w):
    """phi_i(s) = c_i sin(omega_i s + theta_i) / w_i, |c_i| <= 1; phi(0) its value at 0."""
    n = w.size
    c, om, th = rng.uniform(-1, 1, n), rng.uniform(1.0, 40.0, n), rng.uniform(0, 2 * np.pi, n)

    def phi(s):
        return c * np.sin(om * s + th) / w

    return phi, phi(0.0), ()


def _learned_loop():
    from jaxdelay.paper import PAPER_Q0, paper_plant
    from jaxdelay.paper.fts_table import BANDWIDTH, learned_pd, loop_matrices
    from jaxdelay.paper.references import AMPLITUDE

    A0, A1, _ = loop_matrices(paper_plant(), learned_pd(), PAPER_Q0)
    return A0, A1, np.asarray(state_weight(AMPLITUDE, BANDWIDTH))


def _rel(x, ref):
    return np.max(np.abs(np.asarray(x) - np.asarray(ref)) / np.abs(np.asarray(ref)))


# --------------------------------------------------------------------------- closed forms


def test_scalar_dde_closed_form_on_the_grid_and_at_any_time():
    """x' = -0.5 x - 1.5 x(t - 1): X changes sign (at 1.404 and 3.213), so |X| has kinks inside
    the window; G on fts's grid (every third point of 4 segments) and at arbitrary times by
    worst_case_growth, to 1e-9 (observed 5e-11). The horizon at beta / alpha = 1.5 is the
    closed-form crossing of G = 3 - 2 e^{a t} (t < tau), polished."""
    a, b, tau = -0.5, -1.5, 1.0
    A0, A1 = jnp.array([[a]]), jnp.array([[b]])
    zeros = sign_changes(lambda t: scalar_fundamental(t, a, b, tau), 0.0, 4.0, 4001)
    assert len(zeros) == 2 and 1 < zeros[0] < 2 < 3 < zeros[1] < 4

    res = fts(A0, A1, tau, 1.0, 1.5, t_max=4.0)
    ts, g = np.asarray(res.ts), np.asarray(res.growth)
    assert ts[0] == 0.0 and g[0] == pytest.approx(1.0, rel=1e-14) and ts[-1] == 4.0
    assert int(res.unresolved_kinks) == 0
    ref = np.array([scalar_sup_growth(t, a, b, tau, zeros) for t in ts[::3]])
    assert np.allclose(g[::3], ref, rtol=1e-9, atol=0)

    times = np.array([1e-9, 0.37, 1.0 - 1e-7, 1.0, 1.0 + 1e-7, 1.73, zeros[0], 2.5, 3.2, 3.999])
    ref = np.array([scalar_sup_growth(t, a, b, tau, zeros) for t in times])
    assert np.allclose(worst_case_growth(A0, A1, tau, times), ref, rtol=1e-9, atol=0)

    T = math.log(4.0 / 3.0) / abs(a)  # 3 - 2 e^{a T} = 1.5
    assert float(res.horizon) == pytest.approx(T, rel=1e-9)
    assert float(res.t_worst) == float(res.horizon)
    assert float(res.growth_worst) == pytest.approx(1.5, rel=1e-9)
    # margin: max G on [0, t_max] is G(tau) = 3 - 2 e^{a tau} (G rises to tau, then decays)
    assert np.max(g) <= (3 - 2 * math.exp(a * tau)) * (1 + 1e-9)
    assert float(res.margin) == pytest.approx(math.log(1.5 / (3 - 2 * math.exp(a))), rel=1e-9)


def test_ode_limit_sup_norm():
    """tau = 0: G = ||W e^{(A0 + A1) t} W^-1||_inf (scipy expm); the scalar horizon
    ln(ratio) / (a + b)."""
    rng = np.random.default_rng(0)
    A0, A1 = rng.normal(size=(3, 3)), 0.3 * rng.normal(size=(3, 3))
    R = np.array([1.0, 4.0, 0.25])
    ts = np.array([0.1, 0.7, 1.3])
    S = np.diag(np.sqrt(R))
    ref = [np.abs(S @ sl.expm((A0 + A1) * t) @ np.linalg.inv(S)).sum(axis=1).max() for t in ts]
    assert np.allclose(worst_case_growth(A0, A1, 0.0, ts, weight=R), ref, rtol=1e-10)
    res = fts(jnp.array([[0.3]]), jnp.array([[0.2]]), 0.0, 1.0, 2.0, t_max=3.0)
    assert float(res.horizon) == pytest.approx(math.log(2.0) / 0.5, rel=1e-9)


def test_stiff_decoupled_rows_closed_form_beside_m2():
    """Rows x_i' = a_i x_i + (A1 x(t - tau))_i (A0 diagonal): for t < tau, X = e^{A0 t}, so
    G_i = e^{a_i t} + w_i sum_j |A1_ij| / w_j (1 - e^{a_i t}) / |a_i| exactly. Scalar, a = -1e6,
    |b| = 2|a|: G = 2 - e^{a t} (bounded by 2 after 1e-6 s), where M2 reaches
    e^{2at} + tau b^2 (1 - e^{2at}) / (2|a|) = 4e5 (a history spike of width 1/|a| is cheap in
    M2, not in the sup norm). The horizon at beta / alpha = 1.5 is ln 2 / |a| (polished, 1e-9),
    and the maximiser is phi(0) = sign X = 1, phi = sign b = -1 on [-tau, t - tau] (0 after)."""
    a, b, tau = -1e6, -2e6, 0.2
    A0, A1 = jnp.array([[a]]), jnp.array([[b]])
    ts = np.array([0.0, 1e-9, 1e-7, 6e-7, 1e-6, 3e-6, 1e-5, 1e-4, 1e-2, 0.19])
    sup = np.exp(a * ts) + abs(b) * -np.expm1(a * ts) / abs(a)
    m2 = np.exp(2 * a * ts) + tau * b**2 * -np.expm1(2 * a * ts) / (2 * abs(a))
    assert np.allclose(worst_case_growth(A0, A1, tau, ts), sup, rtol=1e-9, atol=0)
    assert np.allclose(worst_case_growth(A0, A1, tau, ts, norm=M2()), m2, rtol=1e-8, atol=0)
    assert sup[-1] <= 2 and m2[-1] > 1e5

    res = fts(A0, A1, tau, 1.0, 1.5, t_max=0.19)
    T = math.log(2.0) / abs(a)
    assert float(res.horizon) == pytest.approx(T, rel=1e-9)
    assert float(res.growth_worst) == pytest.approx(1.5, rel=1e-9)
    assert float(res.margin) == pytest.approx(math.log(1.5 / 2.0), rel=1e-9)
    assert int(res.worst_row) == 0 and float(res.phi_zero[0]) == 1.0
    E, V = bang_bang(res, tau, np.ones(1))  # (zero-width nodes between pieces are dropped)
    assert np.allclose(E, [-tau, T - tau, 0.0], rtol=0, atol=1e-12) and np.all(V == [[-1], [0]])

    # two rows, coupled through A1, weighted: the max over rows, each in closed form
    A0 = np.diag([-1e6, -50.0])
    A1 = np.array([[-1.2e6, 8e5], [30.0, -70.0]])
    R = np.array([4.0, 0.25])
    w, ar = np.sqrt(R), np.diag(A0)
    c = w * np.sum(np.abs(A1) / w[None, :], axis=1)
    rows = np.exp(ar * ts[:, None]) + c * -np.expm1(ar * ts[:, None]) / np.abs(ar)
    assert np.allclose(worst_case_growth(A0, A1, tau, ts, weight=R), rows.max(1), rtol=1e-9)


def test_coupled_weighted_3x3_against_stacked_expm_and_quad():
    """A 3x3 loop (a row at -200 1/s, couplings, A1 non-trivial, R = diag(0.25, 4, 1)): G at
    times over 3 segments against X from the stacked-segment expm and the integral by quad,
    split at the sign changes of every entry of W X A1 W^-1 (there are such kinks): 1e-8
    (observed 4e-11)."""
    A0 = np.array([[-200.0, 30.0, 0.0], [1.0, -0.8, 2.0], [0.5, -1.5, -0.3]])
    A1 = np.array([[40.0, -60.0, 10.0], [0.0, -0.9, 0.4], [-0.6, 0.0, 0.7]])
    tau, R = 0.3, np.array([0.25, 4.0, 1.0])
    X = stacked_fundamental(A0, A1, tau, 3)
    ts = np.array([0.001, 0.17, 0.3, 0.3 + 1e-4, 0.45, 0.75, 0.899])
    refs = [matrix_sup_growth(X, A1, tau, R, t) for t in ts]
    assert sum(k for _, k in refs) > 0  # the integrands have kinks
    g = worst_case_growth(A0, A1, tau, ts, weight=R)
    assert np.allclose(g, [r for r, _ in refs], rtol=1e-8, atol=0)


# --------------------------------------------------------------------------- brute force

# a lightly damped loop whose worst history switches three times (and jumps at s = 0)
A0_2 = np.array([[-0.5, 8.0], [-8.0, -0.3]])
A1_2 = np.array([[0.3, 0.0], [-2.0, 0.5]])
TAU_2, R_2 = 0.5, np.array([1.0, 0.5])


def test_brute_force_maximiser_reaches_G_and_random_histories_stay_below():
    """2-state loop, scipy Radau (rtol 1e-10) by the method of steps: from the returned maximiser
    (bang-bang, |phi|_W = 1; switches smoothed over 1e-5 s) |x(t_worst)|_W reaches G(t_worst)
    within 1 % (observed 6e-7 below, shrinking with the ramp width) and never exceeds it; from
    random piecewise-constant and smooth histories in the box, |x(t)|_W / sup |phi|_W stays
    below G at grid times over 4 segments."""
    tau, R = TAU_2, R_2
    w = np.sqrt(R)
    res = fts(A0_2, A1_2, tau, 1.0, 1e6, weight=R, t_max=2.0)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    assert tau < t_star < 2 * tau  # the whole history acts
    E, V = bang_bang(res, tau, w)
    phi0 = np.asarray(res.phi_zero)
    assert len(E) >= 4  # switches inside the history
    assert np.allclose(box_norm(V, w), 1.0, rtol=1e-14) and box_norm(phi0, w) == 1.0

    nodes, values = smoothed(E, V, phi0, 1e-5)
    x = simulate(A0_2, A1_2, tau, interpolant(nodes, values), phi0, t_star, [t_star], nodes)[-1]
    ratio = box_norm(x, w) / np.max(box_norm(values, w))
    assert 0.99 * g_star <= ratio <= g_star * (1 + 1e-6)

    ts, g = np.asarray(res.ts), np.asarray(res.growth)
    idx = np.unique(np.searchsorted(ts, np.linspace(0.05, 2.0, 12)))
    t_out = ts[idx]
    rng = np.random.default_rng(7)
    histories = [random_step_history(rng, tau, w, 6) for _ in range(3)]
    histories += [random_smooth_history(rng, tau, w) for _ in range(2)]
    for phi, x0, breaks in histories:
        s = np.linspace(-tau, 0.0, 4001)
        norm = max(np.max(box_norm(np.array([phi(v) for v in s]), w)), box_norm(x0, w))
        xs = simulate(A0_2, A1_2, tau, phi, x0, t_out[-1], t_out, breaks)
        assert np.all(box_norm(xs, w) / norm <= g[idx] * (1 + 1e-6))


@pytest.mark.slow
def test_brute_force_on_the_stiff_learned_loop():
    """The learned PD loop (|a22| up to 4e7 1/s, delayed velocity feedback, tau = 0.2 s): the
    peak of G (3.07 at t = 0.2 + 2.4e-6 s) is reached by scipy Radau from the maximiser (62
    switches, smoothed over 1e-8 s) within 1 % (observed 1.6e-8) and not exceeded; random
    histories in the box stay below G."""
    A0, A1, R = _learned_loop()
    tau, w = 0.2, np.sqrt(R)
    res = fts(A0, A1, tau, 1.0, 1e9, weight=R, t_max=0.4)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    assert tau < t_star < tau + 1e-5 and 3 < g_star < 3.2
    E, V = bang_bang(res, tau, w)
    phi0 = np.asarray(res.phi_zero)
    assert np.allclose(box_norm(V, w), 1.0, rtol=1e-14) and box_norm(phi0, w) == 1.0
    nodes, values = smoothed(E, V, phi0, 1e-8)
    x = simulate(A0, A1, tau, interpolant(nodes, values), phi0, t_star, [t_star], nodes)[-1]
    ratio = box_norm(x, w) / np.max(box_norm(values, w))
    assert 0.99 * g_star <= ratio <= g_star * (1 + 1e-6)

    ts, g = np.asarray(res.ts), np.asarray(res.growth)
    idx = np.unique(np.searchsorted(ts, [1e-7, 1e-6, 1e-4, 0.05, 0.15, t_star, 0.3]))
    t_out = ts[idx]
    rng = np.random.default_rng(11)
    for phi, x0, breaks in [
        random_step_history(rng, tau, w, 5),
        random_smooth_history(rng, tau, w),
    ]:
        s = np.linspace(-tau, 0.0, 4001)
        norm = max(np.max(box_norm(np.array([phi(v) for v in s]), w)), box_norm(x0, w))
        xs = simulate(A0, A1, tau, phi, x0, t_out[-1], t_out, breaks)
        assert np.all(box_norm(xs, w) / norm <= g[idx] * (1 + 1e-6))


@pytest.mark.slow
def test_nonlinear_paper_loop_from_the_sup_maximiser_reaches_G():
    """The nonlinear delayed loop (paper robot, learned PD, the equilibrium on q0 that the
    linearisation is taken at) from y_eq + eps phi, phi the smoothed sup-norm maximiser at the
    peak of G (eps = 1e-6), integrated by jaxdelay's adaptive Rodas4 (rtol 1e-9):
    |y(t*) - y_eq|_W / eps is within 2 % of G (observed 2e-8 below) and not above it beyond
    O(eps)."""
    import jaxdelay as jd
    from jaxdelay.loop.closed_loop import ClosedLoop
    from jaxdelay.loop.linearization import linearize
    from jaxdelay.paper import PAPER_Q0, paper_plant
    from jaxdelay.paper.fts_table import learned_pd
    from jaxdelay.reference import JointStep

    A0, A1, R = _learned_loop()
    tau, w = 0.2, np.sqrt(R)
    res = fts(A0, A1, tau, 1.0, 1e9, weight=R, t_max=0.4)
    t_star, g_star = float(res.t_worst), float(res.growth_worst)
    E, V = bang_bang(res, tau, w)
    nodes, values = smoothed(E, V, np.asarray(res.phi_zero), 1e-8)
    q0 = jnp.asarray(PAPER_Q0)
    loop = ClosedLoop(paper_plant(), learned_pd(), JointStep(q0, q0, 0.0))
    lin = linearize(loop)
    assert bool(lin.converged) and np.allclose(lin.A0, A0) and np.allclose(lin.A1, A1)
    y_eq, eps = lin.y, 1e-6
    jn, jv = jnp.asarray(nodes), jnp.asarray(values)

    def history(t):
        return y_eq + eps * jax.vmap(lambda v: jnp.interp(t, jn, v), in_axes=1)(jv)

    sol = jd.solve_dde(
        loop,
        history,
        tau,
        t_star,
        rtol=1e-9,
        atol=1e-16,
        saveat=jnp.array([t_star]),
        max_steps=65536,
    )
    assert int(sol.result) == 0
    dy = (np.asarray(sol.xs[-1]) - np.asarray(y_eq)) / eps
    ratio = box_norm(dy, w) / np.max(box_norm(values, w))
    assert 0.98 * g_star < ratio <= g_star * (1 + 1e-4)


# --------------------------------------------------------------------------- differentiation


def test_gradients_match_finite_differences():
    """d margin / d b, d horizon / d b and d margin / d tau (jacfwd through the polished root)
    against central differences (h = 1e-4) on x' = 0.2 x + b x(t - tau) (G rises, crosses
    beta / alpha = 3 once, at 2.14 s; tau = 0.55 keeps t_max = 3 off the breakpoints k tau):
    1e-5 (observed 3e-8)."""
    a = 0.2
    method = RadauSteps(segments=6)  # tau traced: a static segment count, 6 x 0.55 > 3

    def margin_and_horizon(b, tau):
        r = fts(jnp.array([[a]]), jnp.array([[b]]), tau, 1.0, 3.0, t_max=3.0, method=method)
        return jnp.stack([r.margin, r.horizon])

    # one compilation: values (for the differences) and directional derivatives together
    jvp = jax.jit(lambda b, tau, db, dt: jax.jvp(margin_and_horizon, (b, tau), (db, dt)))
    b, tau, h = 0.4, 0.55, 1e-4
    value, d_b = (np.asarray(v) for v in jvp(b, tau, 1.0, 0.0))
    d_tau = np.asarray(jvp(b, tau, 0.0, 1.0)[1])
    assert value[0] < 0 and 0 < value[1] < 3

    def at(b, tau):
        return np.asarray(jvp(b, tau, 0.0, 0.0)[0])

    fd_b = (at(b + h, tau) - at(b - h, tau)) / (2 * h)
    fd_tau = (at(b, tau + h) - at(b, tau - h)) / (2 * h)
    assert np.all(np.isfinite(d_b)) and np.allclose(d_b, fd_b, rtol=1e-5, atol=0)
    assert np.isclose(d_tau[0], fd_tau[0], rtol=1e-5, atol=0)


def test_jit_and_vmap_over_delay_and_gain_equal_unbatched_calls():
    """jit(vmap(fts)) over (tau, b) with RadauSteps(segments=5) gives the unbatched values."""
    A0 = jnp.array([[-1.0]])
    method = RadauSteps(segments=5)

    def run(tau, b):
        r = fts(A0, jnp.array([[b]]), tau, 1.0, 1.5, t_max=1.5, method=method)
        return r.margin, r.horizon, r.growth_worst, r.growth

    taus = jnp.array([0.3, 0.45, 0.6])
    bs = jnp.array([0.5, 0.9, 1.6])
    batched = jax.jit(jax.vmap(run))(taus, bs)
    assert np.isfinite(batched[1][2]) and np.isinf(batched[1][0])  # one crossing, one not
    for i, (t, b) in enumerate(zip(taus, bs)):
        single = run(float(t), float(b))
        for got, want in zip(batched, single):
            assert np.allclose(got[i], want, rtol=1e-10, atol=0)


@pytest.mark.slow
def test_refined_mesh_agrees_on_the_stiff_learned_loop():
    """RadauSteps().refined() (2x steps, one more sublevel and stage) against the default on the
    learned paper loop (slow: two compilations for n = 10, 20 s): 1e-8 relative (observed
    3e-11) inside the first microsecond (the stiff layer), in the first segment, at the peak
    after the echo, and in the third segment."""
    A0, A1, R = _learned_loop()
    ts = np.array([3e-8, 4e-7, 0.13, 0.2 + 2.4e-6, 0.45])
    g = worst_case_growth(A0, A1, 0.2, ts, weight=R)
    fine = worst_case_growth(A0, A1, 0.2, ts, weight=R, method=RadauSteps().refined())
    assert np.allclose(g, fine, rtol=1e-8, atol=0)
    assert np.asarray(g)[0] < np.asarray(g)[1] < np.asarray(g)[2] < np.asarray(g)[3]


# --------------------------------------------------------------------------- input errors


def test_input_errors_name_the_parameter():
    eye = jnp.eye(2)
    with pytest.raises(ValueError, match="method"):
        worst_case_growth(-eye, eye, 0.1, [0.1], norm=SupNorm(), method=MethodOfSteps())
    with pytest.raises(ValueError, match="norm"):
        fts(-eye, eye, 0.1, 1.0, 2.0, norm="sup")
    with pytest.raises(ValueError, match="segments"):
        jax.jit(lambda t: fts(-jnp.eye(1), jnp.eye(1), t, 1.0, 2.0, t_max=1.0).margin)(0.5)
    with pytest.raises(ValueError, match="segments"):
        jax.jit(lambda t: worst_case_growth(-jnp.eye(1), jnp.eye(1), t, [0.3]))(0.5)
