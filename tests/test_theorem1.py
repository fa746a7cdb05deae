"""Theorem 1 (eq. 23) and the paper's printed matrices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
import jaxdelay.stability as st
from jaxdelay.paper.printed import A_L0, A_L1


def test_pi_variants_closed_form():
    A0 = np.array([[-3.0, 1.0], [0.0, -2.0]])
    A1 = np.array([[0.0, 1.0], [0.0, 0.0]])
    pt = st.pi_matrix(jnp.asarray(A0), jnp.asarray(A1), "theorem")
    pp = st.pi_matrix(jnp.asarray(A0), jnp.asarray(A1), "proof")
    np.testing.assert_allclose(pt, A0.T + A0 + np.diag([0.0, 1.0]) + np.eye(2))
    np.testing.assert_allclose(pp, A0.T + A0 + np.diag([1.0, 0.0]) + np.eye(2))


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


def test_paper_check():
    out = jd.paper.paper_theorem1_check()
    for variant in ("theorem", "proof"):
        c = out["computed"][variant]
        assert not c["positive_definite"]
        assert c["horizon"] == 0.0 and c["log_ratio"] == 0.0
        assert c["lambda_max"] == pytest.approx(1.024e11, rel=1e-3)
        np.testing.assert_allclose(
            c["sigma_pi"],
            np.linalg.eigvalsh(st.pi_matrix(A_L0, A_L1, variant)),
            rtol=1e-9,
            atol=1e-3,
        )
    assert out["printed"]["lambda_max"] == 4.1e7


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
