"""Theorem 1 (eq. 23) and the paper's printed matrices."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay.stability as st
from jaxdelay.paper.printed import A_L0, A_L1


def _symmetric_2x2_eigenvalues(p, q, r):
    """Closed form for [[p, q], [q, r]], ascending: the larger root (p + r)/2 + sign * sqrt(((p -
    r)/2)^2 + q^2) without cancellation, the other as det / larger (p + r != 0 here)."""
    mid, rad = 0.5 * (p + r), math.hypot(0.5 * (p - r), q)
    big = mid + math.copysign(rad, mid)
    other = (p * r - q * q) / big
    return tuple(sorted((other, big)))


def _pi_by_hand(A0, A1, variant):
    """Pi of Theorem 1 entry by entry in plain Python: A0^T + A0 + A1^T A1 (theorem) or
    A1 A1^T (proof, eq. 27) + I."""
    n = len(A0)
    if variant == "theorem":
        quad = [[sum(A1[k][i] * A1[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
    else:
        quad = [[sum(A1[i][k] * A1[j][k] for k in range(n)) for j in range(n)] for i in range(n)]
    return [[A0[j][i] + A0[i][j] + quad[i][j] + (i == j) for j in range(n)] for i in range(n)]


@pytest.mark.parametrize("variant", ["theorem", "proof"])
def test_lambda_max_and_horizon_of_a_2x2_system_against_closed_forms(variant):
    """A non-normal 2x2 system (the two variants differ): Pi built by hand, its eigenvalues in
    closed form, the horizon as the root of the printed inequality (23) found by bisection."""
    A0 = [[0.3, 1.7], [-0.4, 0.2]]
    A1 = [[0.5, 2.0], [0.0, -0.8]]
    tau, alpha, beta = 0.2, 1.0, 5.0
    P = _pi_by_hand(A0, A1, variant)
    lo, hi = _symmetric_2x2_eigenvalues(P[0][0], P[0][1], P[1][1])
    r = st.theorem1(jnp.asarray(A0), jnp.asarray(A1), tau, alpha, beta, variant=variant)
    np.testing.assert_allclose(np.asarray(r.pi), P, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(np.asarray(r.pi_eigenvalues), [lo, hi], rtol=1e-13)
    assert float(r.lambda_max) == pytest.approx(hi, rel=1e-14)
    assert bool(r.positive_definite) == (lo > 0)
    # (1 + tau) exp(lambda_max t) = beta / alpha, solved by bisection on the inequality itself
    a, b = 0.0, 10.0
    for _ in range(200):
        m = 0.5 * (a + b)
        a, b = (m, b) if (1 + tau) * math.exp(hi * m) < beta / alpha else (a, m)
    assert float(r.horizon) == pytest.approx(a, rel=1e-12)
    assert float(r.log_ratio) == pytest.approx(math.log(beta / (alpha * (1 + tau))), rel=1e-15)


def _exact_scalar_dde(a, b, c, tau, t):
    """x' = a x + b x(t - tau), x = c on [-tau, 0], by the method of steps on [0, 2 tau]:
    x = K e^{a t} - b c / a on [0, tau] with K = c (1 + b / a); on [tau, 2 tau]
    x = C e^{a s} + b K s e^{a s} + b^2 c / a^2, s = t - tau, C = x(tau) - b^2 c / a^2."""
    K = c * (1 + b / a)
    x_tau = K * np.exp(a * tau) - b * c / a
    s = t - tau
    first = K * np.exp(a * t) - b * c / a
    d = b * b * c / a**2
    second = (x_tau - d) * np.exp(a * s) + b * K * s * np.exp(a * s) + d
    return np.where(t <= tau, first, second)


def test_horizon_bounds_an_exact_solution_and_is_not_loose():
    """A scalar loop whose exact solution (method of steps, checked by its residual) grows like
    e^{2 a t}: ||x||^2 < beta on [0, horizon), and x(horizon)^2 is within a factor 2 of beta, so a
    horizon from norms instead of squared norms (twice as long) would break the bound."""
    a, b, c, tau, alpha, beta = 2.0, 0.3, 1.0, 0.15, 1.0, 4.0
    # the closed form solves the DDE: central differences of x against a x + b x(t - tau)
    t = np.linspace(0.01, 2 * tau - 0.01, 57)
    t = t[np.abs(t - tau) > 0.01]
    e = 1e-6
    dx = (_exact_scalar_dde(a, b, c, tau, t + e) - _exact_scalar_dde(a, b, c, tau, t - e)) / (2 * e)
    delayed = np.where(t <= tau, c, _exact_scalar_dde(a, b, c, tau, t - tau))
    rhs = a * _exact_scalar_dde(a, b, c, tau, t) + b * delayed
    np.testing.assert_allclose(dx, rhs, rtol=1e-7)

    r = st.theorem1(jnp.array([[a]]), jnp.array([[b]]), tau, alpha, beta)
    assert float(r.lambda_max) == pytest.approx(2 * a + b * b + 1, rel=1e-15)
    T = float(r.horizon)
    assert 0 < T < 2 * tau
    ts = np.linspace(0.0, T, 400, endpoint=False)
    x2 = _exact_scalar_dde(a, b, c, tau, ts) ** 2
    assert np.all(x2 < alpha * (1 + tau) * np.exp(float(r.lambda_max) * ts))
    assert np.all(x2 < beta)
    assert _exact_scalar_dde(a, b, c, tau, np.array(T))[()] ** 2 > beta / 2


def test_footnote_inequality_supports_proof_variant():
    # 2 x^T A1 y <= x^T A1 A1^T x + y^T y holds (proof, eq. 27); with A1^T A1 it can fail.
    rng = np.random.default_rng(0)
    for _ in range(200):
        A1 = rng.normal(size=(3, 3))
        x, y = rng.normal(size=3), rng.normal(size=3)
        assert 2 * x @ A1 @ y <= x @ A1 @ A1.T @ x + y @ y + 1e-12
    A1 = np.array([[0.0, 1.0], [0.0, 0.0]])
    x, y = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    assert 2 * x @ A1 @ y > x @ A1.T @ A1 @ x + y @ y


def test_horizon_cases():
    A0 = -2.0 * jnp.eye(2)
    A1 = 0.5 * jnp.eye(2)
    # Pi = -4 I + 0.25 I + I < 0: bound non-increasing, horizon infinite
    r = st.theorem1(A0, A1, 0.1, 1.0, 2.0)
    assert not bool(r.positive_definite) and float(r.lambda_max) == pytest.approx(-2.75)
    assert np.isinf(float(r.horizon))
    # lambda_max > 0: T = ln(beta / (alpha (1 + tau))) / lambda_max
    A0 = 1.0 * jnp.eye(2)
    r = st.theorem1(A0, A1, 0.1, 1.0, 2.0)
    lam = 2 + 0.25 + 1
    assert float(r.lambda_max) == pytest.approx(lam)
    assert float(r.horizon) == pytest.approx(np.log(2.0 / 1.1) / lam, rel=1e-14)
    assert bool(r.positive_definite) and bool(r.holds_at_zero)
    # beta / alpha <= 1 + tau: no horizon
    r = st.theorem1(A0, A1, 1.0, 1.0, 2.0)
    assert float(r.horizon) == 0.0 and not bool(r.holds_at_zero)


def test_margin_differentiable():
    A1 = 0.5 * jnp.eye(2)

    def m(a, tau):
        return st.theorem1(a * jnp.eye(2), A1, tau, 1.0, 3.0, t_final=2.0).margin

    g = jax.grad(m, argnums=(0, 1))(1.0, 0.1)
    # margin = ln 3 - ln(1.1) - (2a + 1.25) * 2
    assert float(g[0]) == pytest.approx(-4.0)
    assert float(g[1]) == pytest.approx(-1.0 / 1.1)
    h = jax.vmap(lambda t: st.theorem1(jnp.eye(2), A1, t, 1.0, 3.0).horizon)(jnp.array([0.1, 0.5]))
    np.testing.assert_allclose(h, np.log(3.0 / np.array([1.1, 1.5])) / 3.25)


# The printed A_L0, A_L1 (Section 5) decouple states (1, 2) and (9, 10) from the rest: rows 1, 2,
# 9, 10 and columns 1, 2, 9, 10 hold only the entries read here from the printed arrays.
PRINTED_BLOCKS = {  # (A_L0[2i, 2i], A_L1[2i, 2i]) with ones at [2i-1, 2i] in both matrices
    "states 1-2": (-3.9e6, -2.33e5),
    "states 9-10": (-4.2e6, -3.2e5),
}


def _block_pi(a0, a1, variant):
    """Pi of A0 = [[0, 1], [0, a0]], A1 = [[0, 1], [0, a1]] in closed form: (p, q, r)."""
    if variant == "theorem":  # A1^T A1 = [[0, 0], [0, 1 + a1^2]]
        return 1.0, 1.0, 2 * a0 + 1 + a1 * a1 + 1
    return 2.0, 1.0 + a1, 2 * a0 + a1 * a1 + 1  # A1 A1^T = [[1, a1], [a1, a1^2]]


@pytest.mark.parametrize("variant", ["theorem", "proof"])
def test_paper_matrices_against_their_closed_form_blocks(variant):
    """Four of Pi's ten eigenvalues for the printed matrices in closed form (two decoupled 2x2
    blocks); lambda_max is the top one of the states-9-10 block, ~ (A_L1)_{10,10}^2 = 1.024e11,
    not the printed 4.1e7; ln(beta / (alpha (1 + tau))) = ln(3 / 3) = 0, so the horizon is 0."""
    A0, A1 = (np.asarray(m) for m in (A_L0, A_L1))
    for i in (0, 8):
        others = [j for j in range(10) if j not in (i, i + 1)]
        for M in (A0, A1):
            assert not M[np.ix_([i, i + 1], others)].any()
            assert not M[np.ix_(others, [i, i + 1])].any()
    r = st.theorem1(A0, A1, 0.2, 2.5, 3.0, variant=variant)
    ev = np.asarray(r.pi_eigenvalues)
    blocks = PRINTED_BLOCKS.values()
    expected = [_symmetric_2x2_eigenvalues(*_block_pi(*blk, variant)) for blk in blocks]
    top = expected[1][1]
    for lo, hi in expected:  # eigvalsh is accurate to ~eps * ||Pi|| in absolute terms
        assert np.min(np.abs(ev - lo)) <= 1e-14 * top
        assert np.min(np.abs(ev - hi)) <= 1e-14 * top
    assert float(r.lambda_max) == pytest.approx(top, rel=1e-13)
    assert top == pytest.approx(3.2e5**2, rel=1e-3)
    assert not bool(r.positive_definite)  # Pi is indefinite: the theorem's hypothesis fails
    assert float(r.log_ratio) == pytest.approx(0.0, abs=1e-15) and float(r.horizon) == 0.0


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(tau=-0.1), "tau"),
        (dict(alpha=0.0), "alpha"),
        (dict(beta=np.nan), "beta"),
    ],
)
def test_bad_input(kwargs, word):
    args = dict(tau=0.1, alpha=1.0, beta=2.0) | kwargs
    with pytest.raises(ValueError, match=word):
        st.theorem1(jnp.eye(2), jnp.eye(2), **args)
    with pytest.raises(ValueError, match="variant"):
        st.theorem1(jnp.eye(2), jnp.eye(2), 0.1, 1.0, 2.0, variant="other")
