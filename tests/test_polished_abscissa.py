"""Small-degree certified roots and root continuation along tau, against outside truths.

Truths: Lambert W (scipy.special.lambertw) for the scalar equation x' = a x + b x(t - tau),
whose roots are s = a + W_k(b tau e^{-a tau}) / tau; its critical delay in closed form,
tau* = arccos(-a / b) / sqrt(b^2 - a^2) for |b| > |a| (then every tau* + 2 pi j / omega);
and the dense N = 24 solve of today on the paper's printed loop matrices.
"""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import lambertw

import jaxdelay.stability as st
from jaxdelay.paper.printed import A_L0, A_L1
from jaxdelay.stability.delay_margin import crossing_delays
from jaxdelay.stability.polished_abscissa import PolishedGenerator
from jaxdelay.stability.root_continuation import continued_roots
from jaxdelay.stability.spectrum import DenseGenerator


def lambert_roots(a, b, tau, branches=range(-8, 9)):
    r = np.array([a + lambertw(b * tau * np.exp(-a * tau), j) / tau for j in branches])
    return r[np.argsort(-r.real, kind="stable")]


def test_certified_roots_and_gradient_vs_lambert_w():
    a, b, tau = 0.5, -2.0, 0.3
    info = st.rightmost_roots_info(jnp.array([[a]]), jnp.array([[b]]), tau, k=2)
    assert not bool(info.dense)  # the default PolishedGenerator certified its small solve
    truth = lambert_roots(a, b, tau)
    for s in np.asarray(info.roots):
        assert np.min(np.abs(truth - s)) < 1e-12 * abs(s)
    # implicit-function gradient of the abscissa against the closed form's central difference
    g = jax.grad(lambda bb: st.spectral_abscissa(jnp.array([[a]]), jnp.reshape(bb, (1, 1)), tau))
    h = 1e-6
    fd = (lambert_roots(a, b + h, tau)[0].real - lambert_roots(a, b - h, tau)[0].real) / (2 * h)
    np.testing.assert_allclose(float(g(b)), fd, rtol=1e-7)


def test_failed_certificate_falls_back_to_the_dense_solve():
    # x' = -x(t - 1): six rightmost roots reach |s tau| ~ 14, beyond what degrees 6 and 12
    # agree on, so the dense N = 24 solve answers (bit for bit)
    A0, A1 = jnp.zeros((1, 1)), -jnp.ones((1, 1))
    info = st.rightmost_roots_info(A0, A1, 1.0, k=6, method=PolishedGenerator())
    dense = st.rightmost_roots_info(A0, A1, 1.0, k=6, method=DenseGenerator())
    assert bool(info.dense)
    np.testing.assert_array_equal(np.asarray(info.roots), np.asarray(dense.roots))
    truth = lambert_roots(0.0, -1.0, 1.0)
    for s in np.asarray(info.roots)[np.asarray(info.converged)]:
        assert np.min(np.abs(truth - s)) < 1e-12 * abs(s)


def test_continuation_and_crossings_vs_closed_form():
    a, b = -1.0, -2.0  # stable at tau = 0 (a + b < 0); |b| > |a|: crossings
    om = np.sqrt(b * b - a * a)
    tau_star = np.arccos(-a / b) / om
    cross = crossing_delays(np.array([[a]]), np.array([[b]]), 3.0 * tau_star)
    np.testing.assert_allclose(cross, tau_star + 2 * np.pi * np.arange(cross.size) / om, rtol=1e-12)
    taus = np.linspace(0.05, 3.0, 60)[::-1]  # any order
    res = continued_roots(jnp.array([[a]]), jnp.array([[b]]), taus, k=2)
    truth = np.array([lambert_roots(a, b, t)[0].real for t in taus])
    np.testing.assert_allclose(res.abscissa, truth, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(res.stable, taus < tau_star)
    assert res.global_solve.sum() < taus.size // 2  # continuation did the work


def test_paper_loop_matches_todays_dense_solve():
    A0, A1 = jnp.asarray(A_L0), jnp.asarray(A_L1)
    dense = jax.jit(lambda t: st.spectral_abscissa(A0, A1, t, method=DenseGenerator()))
    assert abs(float(st.spectral_abscissa(A0, A1, 0.2)) - float(dense(0.2))) <= 1e-9
    taus = np.linspace(0.05, 0.4, 8)
    today = [float(dense(t)) for t in taus]
    res = continued_roots(A0, A1, taus)
    np.testing.assert_allclose(res.abscissa, today, rtol=0, atol=1e-9)
