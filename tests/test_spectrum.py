"""Characteristic roots and spectral abscissa against outside truths.

Truths: Lambert W (scipy.special.lambertw) for scalar equations, Hayes' closed-form stability
region, eig(A0 + A1) at tau = 0, finite differences for the IFT gradients, and an independent
sign-change check of det M(s) for the paper's matrices.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.core import jaxprs_in_params
from scipy.optimize import brentq
from scipy.special import lambertw

import jaxdelay.stability as st
from jaxdelay.paper.printed import A_L0, A_L1
from jaxdelay.stability.spectrum import eigvals_one_at_a_time

sa_jit = jax.jit(st.spectral_abscissa)


def lambert_roots(a, b, tau, branches=range(-6, 7)):
    # s - a - b e^{-s tau} = 0  <=>  s = a + W_k(b tau e^{-a tau}) / tau
    return np.array([a + lambertw(b * tau * np.exp(-a * tau), k) / tau for k in branches])


@pytest.mark.parametrize("a, b, tau", [(0.0, -1.0, 1.0), (-1.0, 0.5, 2.0), (0.5, -2.0, 0.3)])
def test_scalar_roots_vs_lambert_w(a, b, tau):
    info = st.rightmost_roots_info(jnp.array([[a]]), jnp.array([[b]]), tau, k=6)
    assert bool(jnp.all(info.converged))
    truth = lambert_roots(a, b, tau)
    truth = truth[np.argsort(-truth.real)]
    for s in np.asarray(info.roots):
        err = np.min(np.abs(truth - s))
        assert err <= 1e-10 * abs(s) + 1e-13
    # principal branch is the rightmost root for real b (Shinozaki & Mori 2006)
    assert float(info.abscissa) == pytest.approx(truth[0].real, rel=1e-12, abs=1e-14)
    assert np.all(np.asarray(info.residuals) < 1e-14)


def hayes_boundary(a, tau):
    """Hayes (1950) oscillatory boundary of x' = a x + b x(t - tau), a tau < 1.

    A root s = i omega gives a = omega cot(xi), b = -omega / sin(xi) with xi = omega tau in
    (0, pi): xi solves xi = a tau tan(xi); the region is a tau < 1, a + b < 0, b > b_c.
    """
    from scipy.optimize import brentq

    if a == 0:
        xi = np.pi / 2
    elif a * tau < 0:
        xi = brentq(lambda x: np.tan(x) - x / (a * tau), np.pi / 2 + 1e-12, np.pi - 1e-12)
    else:
        xi = brentq(lambda x: np.tan(x) - x / (a * tau), 1e-9, np.pi / 2 - 1e-12)
    return -xi / (tau * np.sin(xi)), xi


@pytest.mark.parametrize("a", [-2.0, -0.5, 0.0, 0.5])
def test_hayes_region(a):
    tau = 1.0
    b_c, xi = hayes_boundary(a, tau)
    # on the boundary: a root i omega with omega = xi / tau
    info = st.rightmost_roots_info(jnp.array([[a]]), jnp.array([[b_c]]), tau, k=2)
    assert float(info.abscissa) == pytest.approx(0.0, abs=1e-10)
    assert abs(abs(complex(info.roots[0]).imag) - xi / tau) < 1e-9
    for b, stable in ((b_c * 0.97, True), (b_c * 1.03, False), (-a + 0.05, False)):
        if b >= -a and stable:
            continue
        sa = float(sa_jit(jnp.array([[a]]), jnp.array([[b]]), tau))
        assert (sa < 0) == stable


def test_tau_zero_is_eig_of_sum():
    rng = np.random.default_rng(1)
    A0, A1 = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    r = st.rightmost_roots(A0, A1, 0.0, k=4)
    ev = np.linalg.eigvals(A0 + A1)
    ev = ev[np.argsort(-ev.real)]
    np.testing.assert_allclose(np.sort(r.real)[::-1], ev.real, rtol=1e-12)
    assert float(st.spectral_abscissa(A0, A1, 0.0)) == pytest.approx(ev.real[0], rel=1e-12)


def test_gradients_vs_finite_differences():
    rng = np.random.default_rng(2)
    n = 3
    A0 = -2.0 * np.eye(n) + 0.4 * rng.normal(size=(n, n))
    A1 = 0.6 * rng.normal(size=(n, n))
    tau = 0.7
    g0, g1, gt = jax.grad(st.spectral_abscissa, argnums=(0, 1, 2))(A0, A1, tau)
    f = lambda a0, a1, t: float(st.spectral_abscissa(a0, a1, t))  # noqa: E731
    h = 1e-6
    fd_t = (f(A0, A1, tau + h) - f(A0, A1, tau - h)) / (2 * h)
    assert float(gt) == pytest.approx(fd_t, rel=1e-6, abs=1e-9)
    for i, j in [(0, 0), (1, 2), (2, 1)]:
        E = np.zeros((n, n))
        E[i, j] = h
        fd0 = (f(A0 + E, A1, tau) - f(A0 - E, A1, tau)) / (2 * h)
        fd1 = (f(A0, A1 + E, tau) - f(A0, A1 - E, tau)) / (2 * h)
        assert float(g0[i, j]) == pytest.approx(fd0, rel=1e-6, abs=1e-9)
        assert float(g1[i, j]) == pytest.approx(fd1, rel=1e-6, abs=1e-9)


def test_root_jvp_scalar_closed_form():
    # s = b e^{-s tau}: ds/dtau = -s^2 / (1 + s tau), ds/db = e^{-s tau} / (1 + s tau)
    b, tau = -1.0, 1.0

    def root(bb, t):
        return st.rightmost_roots(jnp.zeros((1, 1)), jnp.reshape(bb, (1, 1)), t, k=1)[0]

    s, ds = jax.jvp(root, (b, tau), (0.0, 1.0))
    s, ds = complex(s), complex(ds)
    assert abs(ds - (-(s**2) / (1 + s * tau))) < 1e-10 * abs(ds)
    s, ds = jax.jvp(root, (b, tau), (1.0, 0.0))
    s, ds = complex(s), complex(ds)
    assert abs(ds - np.exp(-s * tau) / (1 + s * tau)) < 1e-10 * abs(ds)


def test_vmap_over_tau_and_matrices():
    a, b = -1.0, -2.0
    taus = jnp.array([0.0, 0.5, 1.0, 1.5])
    sa = jax.vmap(lambda t: st.spectral_abscissa(jnp.array([[a]]), jnp.array([[b]]), t))(taus)
    truth = [a + b] + [lambert_roots(a, b, float(t), [0])[0].real for t in taus[1:]]
    np.testing.assert_allclose(sa, truth, rtol=1e-10)
    A1s = jnp.stack([jnp.array([[bb]]) for bb in (-0.5, -1.0, -2.0)])
    sa = jax.vmap(lambda m: sa_jit(jnp.array([[a]]), m, 1.0))(A1s)
    truth = [lambert_roots(a, bb, 1.0, [0])[0].real for bb in (-0.5, -1.0, -2.0)]
    np.testing.assert_allclose(sa, truth, rtol=1e-10)


def test_paper_matrices_rightmost_roots():
    info = st.rightmost_roots_info(A_L0, A_L1, 0.2, k=8)
    assert bool(jnp.all(info.converged)) and not bool(info.unconverged_right)
    r = np.asarray(info.roots)
    # independent check: det M(s) of the system without the zero columns 1, 3, 9 changes
    # sign across the rightmost real root (unstable: s > 0)
    keep = [i for i in range(10) if i not in (0, 2, 8)]
    B0, B1 = A_L0[np.ix_(keep, keep)], A_L1[np.ix_(keep, keep)]

    def det(s):
        return np.linalg.det(s * np.eye(7) - B0 - B1 * np.exp(-0.2 * s))

    s0 = r[0].real
    assert s0 > 0 and abs(r[0].imag) == 0.0
    assert det(0.99 * s0) * det(1.01 * s0) < 0
    np.testing.assert_allclose(s0, brentq(det, 0.99 * s0, 1.01 * s0, xtol=1e-20), rtol=1e-8)
    # three structural zeros, then a real root near -4e-6 and the near-neutral chain
    assert np.all(np.abs(r[1:4]) < 1e-12)
    assert -4.1e-6 < r[4].real < -3.9e-6
    np.testing.assert_allclose(np.abs(r[5].imag), np.pi / 0.2, rtol=1e-3)
    assert -3e-5 < r[5].real < 0
    # N-independence of the rightmost roots (the chain is resolved from N = 20 on)
    r2 = np.asarray(st.rightmost_roots(A_L0, A_L1, 0.2, k=8, N=48))
    np.testing.assert_allclose(r2[[0, 4, 5]].real, r[[0, 4, 5]].real, rtol=1e-6)
    np.testing.assert_allclose(np.abs(r2[5].imag), np.abs(r[5].imag), rtol=1e-12)


def test_timing_10_state(capsys):
    sa_jit(A_L0, A_L1, 0.2).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(3):
        sa_jit(A_L0, A_L1, 0.2).block_until_ready()
    dt = (time.perf_counter() - t0) / 3
    with capsys.disabled():
        print(f"\n10-state spectral_abscissa (N=24) after compile: {dt * 1e3:.1f} ms")
    assert dt < 5.0


@pytest.mark.parametrize(
    "args, word",
    [
        ((np.ones((2, 3)), np.ones((2, 3)), 0.1), "A0"),
        ((np.eye(2), np.eye(3), 0.1), "same shape"),
        ((np.eye(2), np.eye(2), -0.1), "tau"),
        ((np.eye(2) * np.nan, np.eye(2), 0.1), "finite"),
        ((np.eye(2), np.eye(2), np.inf), "tau"),
    ],
)
def test_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        st.rightmost_roots(*args)
    with pytest.raises(ValueError, match=word):
        st.spectral_abscissa(*args)


def test_bad_k():
    for k in (0, -1, 2.5):
        with pytest.raises(ValueError, match="k"):
            st.rightmost_roots(np.eye(2), np.eye(2), 0.1, k=k)


def test_unpolished_candidates_are_flagged():
    # without Newton, coarse-grid generator eigenvalues fail the backward-error check and are
    # reported as NaN by rightmost_roots, never as roots
    info = st.rightmost_roots_info(
        jnp.zeros((1, 1)), -jnp.ones((1, 1)), 1.0, k=4, N=4, newton_iters=0
    )
    assert not bool(jnp.all(info.converged))
    assert np.all(np.asarray(info.residuals)[~np.asarray(info.converged)] > 1e-12)
    # with Newton, whatever is returned is a true root (Lambert W), the rest is NaN
    r = np.asarray(st.rightmost_roots(jnp.zeros((1, 1)), -jnp.ones((1, 1)), 1.0, k=4, N=4))
    truth = lambert_roots(0.0, -1.0, 1.0)
    finite = r[np.isfinite(r)]
    assert finite.size >= 2
    for s in finite:
        assert np.min(np.abs(truth - s)) < 1e-12 * abs(s)


def test_vmapped_eigenvalues_never_reach_lapack_as_a_batch():
    """Under (nested) vmap the generator's eigenvalues equal numpy's matrix by matrix, and the
    eig primitive only ever sees one matrix: the batched LAPACK kernel (the several-CPU-device
    deadlock of tests/test_sharded_sweep.py) is never called."""
    rng = np.random.default_rng(0)
    M = rng.standard_normal((2, 3, 6, 6))
    f = jax.vmap(jax.vmap(eigvals_one_at_a_time))
    got = np.asarray(jax.jit(f)(M))
    for i in np.ndindex(2, 3):
        truth = np.sort_complex(np.linalg.eigvals(M[i]))
        np.testing.assert_allclose(np.sort_complex(got[i]), truth, rtol=1e-12, atol=1e-12)

    def eig_shapes(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "eig":
                yield eqn.invars[0].aval.shape
            for sub in jaxprs_in_params(eqn.params):
                yield from eig_shapes(sub)

    assert set(eig_shapes(jax.make_jaxpr(f)(M).jaxpr)) == {(6, 6)}


def test_one_lapack_thread_limits_blas_threads():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    with st.one_lapack_thread():
        inside = [d["num_threads"] for d in threadpoolctl.threadpool_info()
                  if d["user_api"] == "blas"]  # fmt: skip
    assert inside and all(n == 1 for n in inside)
