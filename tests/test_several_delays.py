"""Characteristic roots with several discrete delays, ``x' = A0 x + sum_k A1[k] x(t - tau_k)``
(``jaxdelay.stability.spectral_abscissa`` with stacked ``A1`` ``(m, n, n)`` and ``tau`` ``(m,)``).

Truths from outside the code under test:

* the scalar two-delay equation ``x' = a x + b1 x(t - tau1) + b2 x(t - tau2)``: its critical
  ``tau1`` (``tau2`` fixed) from the imaginary-axis crossing, ``b1 e^{-i w tau1} = i w - a - b2
  e^{-i w tau2}``, solved by scipy's ``brentq`` for ``|.| = |b1|``;
* equal delays reduce to the one-delay system with ``A1 = sum_k A1[k]``, and a zero delay to
  ``A0 + A1[k]`` (both computed by the one-delay code, independently tested);
* the derivative of the abscissa in a delay against central finite differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from jaxdelay.stability import DenseGenerator, spectral_abscissa

A, B1, B2, TAU2 = -1.0, -2.0, 0.5, 0.3


def _critical_tau1(a=A, b1=B1, b2=B2, tau2=TAU2):
    def Z(w):
        return 1j * w - a - b2 * np.exp(-1j * w * tau2)

    ws = np.linspace(1e-6, 20.0, 20001)
    f = np.abs(Z(ws)) - abs(b1)
    taus = []
    for i in np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:])):
        w = brentq(lambda w: abs(Z(w)) - abs(b1), ws[i], ws[i + 1], xtol=1e-15)
        phase = -np.angle(Z(w) / b1)
        taus.append(np.mod(phase, 2 * np.pi) / w)
    return min(taus)


def _system(tau1):
    A0 = jnp.array([[A]])
    A1 = jnp.array([[[B1]], [[B2]]])
    return A0, A1, jnp.array([tau1, TAU2])


@pytest.mark.parametrize("method", [None, DenseGenerator()])
def test_scalar_two_delay_critical_delay_from_the_crossing(method):
    t_star = _critical_tau1()
    assert 0.05 < t_star < 2.0
    absc = [float(spectral_abscissa(*_system(t), method=method)) for t in (0.99 * t_star, t_star)]
    assert absc[0] < 0
    assert abs(absc[1]) < 1e-9
    assert float(spectral_abscissa(*_system(1.01 * t_star), method=method)) > 0


def test_equal_and_zero_delays_reduce_to_one_delay():
    rng = np.random.default_rng(3)
    A0 = jnp.asarray(rng.standard_normal((3, 3)) - 3.0 * np.eye(3))
    A1 = jnp.asarray(0.4 * rng.standard_normal((2, 3, 3)))
    equal = spectral_abscissa(A0, A1, jnp.array([0.7, 0.7]))
    one = spectral_abscissa(A0, A1[0] + A1[1], 0.7)
    assert abs(float(equal) - float(one)) < 1e-10
    zero = spectral_abscissa(A0, A1, jnp.array([0.0, 0.7]))
    folded = spectral_abscissa(A0 + A1[0], A1[1], 0.7)
    assert abs(float(zero) - float(folded)) < 1e-10


def test_abscissa_derivative_in_each_delay_matches_finite_differences():
    A0, A1, _ = _system(0.0)
    taus = jnp.array([0.4, TAU2])
    grad = jax.grad(lambda t: spectral_abscissa(A0, A1, t))(taus)
    h = 1e-6
    for k in range(2):
        e = jnp.zeros(2).at[k].set(h)
        fd = (spectral_abscissa(A0, A1, taus + e) - spectral_abscissa(A0, A1, taus - e)) / (2 * h)
        assert abs(float(grad[k]) - float(fd)) < 1e-6 * (abs(float(fd)) + 1.0)


def test_input_errors_name_the_parameter():
    A0, A1, _ = _system(0.1)
    with pytest.raises(ValueError, match=r"tau must have one delay per matrix"):
        spectral_abscissa(A0, A1, 0.1)
    with pytest.raises(ValueError, match=r"tau\[1\]"):
        spectral_abscissa(A0, A1, jnp.array([0.1, -0.2]))


@pytest.mark.slow
def test_paper_pid_loop_sensing_and_actuation_delays_add_up():
    """The paper PID loop with the measurement 0.12 s and the command 0.08 s late (three
    delays: 0.08 on the integrator's command, 0.12 on its input, 0.2 on the state feedback) has
    the one-delay abscissa at 0.2 s: every feedback path runs through both delays (the Schur
    complement of the characteristic matrix holds e^{-s (tau_s + tau_a)} only). Splitting the
    sensing delay by joint group with equal delays gives it too."""
    import jaxdelay as jd
    from jaxdelay.paper.model_stability_section import build_controllers
    from jaxdelay.reference import JointStep

    plant, q0 = jd.paper_plant(), jnp.asarray(jd.paper.PAPER_Q0)
    pid = build_controllers(plant, q0)["pid"]
    lin = jd.linearize(jd.ClosedLoop(plant, pid, JointStep(q0, q0, 0.0)))
    one = float(spectral_abscissa(lin.A0, lin.A1, 0.2))
    A0, A1 = lin.sensing_and_actuation()
    three = float(spectral_abscissa(A0, A1, jnp.array([0.08, 0.12, 0.2])))
    assert abs(three - one) < 1e-9 * (abs(one) + 1.0)
    A0, A1 = lin.joint_delays([[0, 1, 2], [3, 4]])
    assert np.allclose(np.sum(np.asarray(A1), axis=0), np.asarray(lin.A1), rtol=0, atol=0)
    assert abs(float(spectral_abscissa(A0, A1, jnp.array([0.2, 0.2]))) - one) < 1e-9
    with pytest.raises(ValueError, match="every joint"):
        lin.joint_delays([[0, 1], [3, 4]])
