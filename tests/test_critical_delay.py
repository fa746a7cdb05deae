"""Critical delay against closed forms and a published example."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay.stability as st
from jaxdelay.paper.printed import A_L0, A_L1


def scalar_truth(a, b):
    """x' = -a x + b x(t - tau), a > 0, |b| > a: root i omega with i omega + a = b e^{-i omega
    tau}; |.|^2 gives omega = sqrt(b^2 - a^2); real part cos(omega tau) = a / b, imaginary part
    sin(omega tau) = -omega / b, so omega tau = atan2(-omega / b, a / b) mod 2 pi."""
    om = np.sqrt(b * b - a * a)
    phi = np.mod(np.arctan2(-om / b, a / b), 2 * np.pi)
    return phi / om, om


@pytest.mark.parametrize("a, b", [(1.0, -2.0), (1.0, 2.0), (0.5, -3.0), (0.0, -1.0)])
def test_scalar_closed_form(a, b):
    if a == 0.0 and b == -1.0:
        # x' = -x(t - tau): tau_c = pi / 2 (classical)
        tau_true, om_true = np.pi / 2, 1.0
    else:
        tau_true, om_true = scalar_truth(a, b)
    r = st.critical_delay_info(np.array([[-a]]), np.array([[b]]))
    if b > a:  # a + b > 0 at tau = 0: unstable for every delay
        assert r.tau == 0.0 and r.status == "unstable_at_zero"
        return
    assert r.tau == pytest.approx(tau_true, rel=1e-12)
    assert r.omega == pytest.approx(om_true, rel=1e-12)
    assert r.crossings[0][2] == 1


def test_delay_independent_and_unstable():
    # |b| < a: stable for every delay (Hayes)
    assert np.isinf(float(st.critical_delay(np.array([[-2.0]]), np.array([[1.0]]))))
    assert np.isinf(float(st.critical_delay(np.array([[-2.0]]), np.array([[-1.0]]))))
    assert float(st.critical_delay(np.array([[1.0]]), np.array([[-0.5]]))) == 0.0


def test_published_2x2_example():
    """Gu, Kharitonov & Chen, Stability of Time-Delay Systems (Birkhauser 2003), the standard
    example A0 = [[-2, 0], [0, -0.9]], A1 = [[-1, 0], [-1, -1]]: delay margin 6.1725 (quoted in
    many delay-dependent LMI papers as the analytical bound). Closed form: the second
    diagonal factor s + 0.9 + e^{-s tau} gives omega = sqrt(1 - 0.81), tau = arccos(-0.9) / omega.
    A non-orthogonal similarity transform couples the states without changing the spectrum."""
    A0 = np.array([[-2.0, 0.0], [0.0, -0.9]])
    A1 = np.array([[-1.0, 0.0], [-1.0, -1.0]])
    om = np.sqrt(1 - 0.81)
    tau_true = np.arccos(-0.9) / om
    assert tau_true == pytest.approx(6.1725, abs=1e-4)
    r = st.critical_delay_info(A0, A1)
    assert r.tau == pytest.approx(tau_true, rel=1e-12)
    T = np.array([[1.0, 2.0], [0.5, 3.0]])
    Ti = np.linalg.inv(T)
    r2 = st.critical_delay_info(Ti @ A0 @ T, Ti @ A1 @ T)
    assert r2.tau == pytest.approx(tau_true, rel=1e-10)
    # spectral abscissa changes sign at the critical delay (independent code path)
    below = float(st.spectral_abscissa(A0, A1, 0.99 * tau_true))
    above = float(st.spectral_abscissa(A0, A1, 1.01 * tau_true))
    assert below < 0 < above


def test_coupled_system_vs_spectrum():
    # x'' + x' + 2 x = -k x(t - tau) written as first order; check tau_c by the spectrum
    A0 = np.array([[0.0, 1.0], [-2.0, -1.0]])
    A1 = np.array([[0.0, 0.0], [-1.5, 0.0]])
    r = st.critical_delay_info(A0, A1)
    assert r.status == "ok" and np.isfinite(r.tau)
    # closed form: s^2 + s + 2 + 1.5 e^{-s tau} = 0 at s = i w: |2 - w^2 + i w| = 1.5
    w2 = np.roots([1.0, -3.0, 4.0 - 2.25])
    w = np.sqrt(np.max(w2.real))
    phi = np.mod(np.angle(-(2 - w * w + 1j * w) / 1.5) * -1, 2 * np.pi)
    assert r.omega == pytest.approx(w, rel=1e-12)
    assert r.tau == pytest.approx(phi / w, rel=1e-12)
    assert float(st.spectral_abscissa(A0, A1, 1.02 * r.tau)) > 0
    assert float(st.spectral_abscissa(A0, A1, 0.98 * r.tau)) < 0


def test_jit_and_vmap():
    A0s = jnp.stack([jnp.array([[-1.0]]), jnp.array([[-0.5]])])
    A1 = jnp.array([[-2.0]])
    out = jax.jit(jax.vmap(lambda a: st.critical_delay(a, A1)))(A0s)
    truth = [scalar_truth(1.0, -2.0)[0], scalar_truth(0.5, -2.0)[0]]
    np.testing.assert_allclose(out, truth, rtol=1e-12)


def test_paper_matrices():
    r = st.critical_delay_info(A_L0, A_L1)
    assert r.structural_zeros == 3
    assert r.status == "unstable_at_zero" and r.tau == 0.0
    # at tau = 0 the system is x' = (A0 + A1) x: its rightmost eigenvalue by numpy's eig
    # (unpolished, so agreement to the conditioning of this near-zero root)
    truth = np.max(np.linalg.eigvals(A_L0 + A_L1).real)
    np.testing.assert_allclose(r.abscissa_at_zero, truth, rtol=1e-4)


def test_bad_input():
    with pytest.raises(ValueError, match="A1"):
        st.critical_delay(np.eye(2), np.ones((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        st.critical_delay_info(np.eye(2), np.full((2, 2), np.inf))
