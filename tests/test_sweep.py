"""Vmapped and sharded sweeps against truths that do not come from the sweep: the closed-form
critical delay of the one-joint loop, one-at-a-time evaluation, Theorem 1's formula, a serial
optimisation; and no retracing for a repeated call or a new size in the same bucket."""

import jax.numpy as jnp
import numpy as np
import pytest
from _plants import slide as one_joint_slide

import jaxdelay.design as jdd
from jaxdelay.control import DelayedPD
from jaxdelay.design import sweep
from jaxdelay.design.sweep import bucket_size, critical_delays, delay_sweep, gain_map
from jaxdelay.optimize import minimize_scan
from jaxdelay.reference import JointStep


@pytest.fixture(scope="module")
def plant():
    return one_joint_slide()


@pytest.fixture(scope="module")
def problem(plant):
    terms = (jdd.Tracking(0.01), jdd.Theorem1Margin(1.0, 3.0, weight=0.0))
    return jdd.DesignProblem(
        plant, JointStep([0.0], [0.01], 0.1), 0.05, 1.0, 4e-3, terms, x0=jnp.zeros(2)
    )


def _pd(plant, bandwidth, kv=0.02):
    unit = plant.motors.back_emf_gain()
    return DelayedPD(bandwidth * unit, kv * unit)


def closed_form_critical_delay(A0, A1) -> float:
    """Smallest delay at which x'' = a1 x' + a0 x + b1 x'(t - tau) + b0 x(t - tau) loses
    stability (companion matrices A0 = [[0, 1], [a0, a1]], A1 = [[0, 0], [b0, b1]]): at s = i w
    the characteristic equation -w^2 - i a1 w - a0 = e^{-i w tau} (b0 + i b1 w) needs
    |.| equal on both sides, a quadratic in w^2, and then tau from the phase."""
    (a0, a1), (b0, b1) = A0[1], A1[1]
    assert a1 + b1 < 0 and a0 + b0 < 0  # stable without delay
    roots = np.roots([1.0, 2 * a0 + a1**2 - b1**2, a0**2 - b0**2])
    taus = []
    for w2 in roots[np.isreal(roots)].real:
        if w2 > 0:
            w = np.sqrt(w2)
            z = (-(w**2) - a0 - 1j * a1 * w) / (b0 + 1j * b1 * w)
            taus.append(np.mod(-np.angle(z), 2 * np.pi) / w)
    return min(taus) if taus else np.inf


def test_delay_sweep_against_closed_form_critical_delay_and_one_at_a_time(problem, plant):
    pd = _pd(plant, 30.0)
    lin = problem.linearize(pd)
    A0, A1 = np.asarray(lin.A0), np.asarray(lin.A1)
    # the one-joint loop is a companion system: (q, q') with the delayed feedback in row 2
    np.testing.assert_array_equal(A0[0], [0.0, 1.0])
    np.testing.assert_array_equal(A1[0], [0.0, 0.0])
    truth = closed_form_critical_delay(A0, A1)
    tc = float(critical_delays(problem, [pd])[0])
    np.testing.assert_allclose(tc, truth, rtol=1e-9)
    assert 0.01 < tc < 0.2  # a 30 rad/s loop loses stability at a delay of order 1/30 s
    taus = np.linspace(0.0, 2 * tc, 10)  # no grid point at tc itself
    out = delay_sweep(problem, pd, taus)
    assert isinstance(out, sweep.DelaySweep) and out.metrics.tracking.shape == (10, 1)
    # the Chebyshev spectrum and the closed-form critical delay are independent algorithms
    np.testing.assert_array_equal(out.metrics.stable, taus < truth)
    long = problem.with_max_delay(taus[-1])
    for i in (0, 4, 9):
        one = long.with_delay(taus[i]).metrics(pd)
        np.testing.assert_allclose(out.metrics.tracking[i], one.tracking, rtol=1e-10)
        np.testing.assert_allclose(out.metrics.abscissa[i], one.abscissa, rtol=1e-10, atol=1e-12)
    # Theorem 1's horizon, ln(beta / (alpha (1 + tau))) / lambda_max(A0 + A0^T + A1^T A1 + I),
    # from its formula; Pi does not depend on tau
    lam = np.linalg.eigvalsh(A0.T + A0 + A1.T @ A1 + np.eye(2)).max()
    np.testing.assert_allclose(
        out.metrics.theorem1_horizon, np.log(3 / (1 + taus)) / lam, rtol=1e-9
    )
    # compiled once: the same call, and 12 delays (the same bucket of 16), do not retrace
    before = sweep.trace_counts["delay_sweep"]
    again = delay_sweep(problem, pd, taus)
    np.testing.assert_array_equal(again.metrics.abscissa, out.metrics.abscissa)
    twelve = delay_sweep(problem, pd, np.linspace(0.0, 2 * tc, 12))
    assert twelve.metrics.abscissa.shape == (12,)
    assert sweep.trace_counts["delay_sweep"] == before
    # the deprecated dict API gives the same numbers
    old = delay_sweep(jdd.PDDesign(problem), {"Kp": pd.Kp, "Kv": pd.Kv}, taus)
    np.testing.assert_array_equal(old["abscissa"], out.metrics.abscissa)
    assert sweep.trace_counts["delay_sweep"] == before


@pytest.mark.slow  # 22 s; the default degree is checked against closed forms above
def test_delay_sweep_at_a_smaller_chebyshev_degree(problem, plant):
    """N = 6 (a 14 x 14 generator instead of 50 x 50) resolves this loop's rightmost roots: the
    polished abscissa equals the problem's N = 24 one and the stability flags equal the
    closed-form critical delay's."""
    pd = _pd(plant, 30.0)
    lin = problem.linearize(pd)
    truth = closed_form_critical_delay(np.asarray(lin.A0), np.asarray(lin.A1))
    taus = np.linspace(0.0, 2 * truth, 10)
    coarse = delay_sweep(problem, pd, taus, N=6).metrics
    np.testing.assert_array_equal(coarse.stable, taus < truth)
    one = problem.with_max_delay(taus[-1]).with_delay(taus[7]).metrics(pd)
    np.testing.assert_allclose(coarse.abscissa[7], one.abscissa, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="N must be"):
        delay_sweep(problem, pd, taus, N=2)


def test_bucket_sizes():
    assert [bucket_size(n) for n in (1, 2, 3, 5, 8, 9, 100)] == [1, 2, 4, 8, 8, 16, 128]
    assert bucket_size(5, 3) == 9 and bucket_size(3, 4) == 4


def test_gain_map_stable_region_matches_critical_delays(problem, plant):
    kp, kv = np.asarray([5.0, 30.0, 120.0]), np.asarray([0.0, 0.05])
    pd = _pd(plant, 1.0)
    chart = gain_map(problem, pd, kp, kv, 0.05)
    unit = plant.motors.back_emf_gain()
    pds = [DelayedPD(p * unit, v * unit) for v in kv for p in kp]
    tc = critical_delays(problem, pds).reshape(len(kv), len(kp))
    np.testing.assert_array_equal(np.asarray(chart.stable), tc > 0.05)
    assert np.asarray(chart.stable).any() and not np.asarray(chart.stable).all()
    before = sweep.trace_counts["gain_map"], sweep.trace_counts["critical_delays"]
    again = gain_map(jdd.PDDesign(problem), kp, kv, 0.05)  # deprecated form, same compile
    np.testing.assert_array_equal(again.abscissa, chart.abscissa)
    critical_delays(problem, pds[:5])  # a new size in the same bucket of 8
    assert (sweep.trace_counts["gain_map"], sweep.trace_counts["critical_delays"]) == before


def test_minimize_scan_reaches_a_known_minimum():
    target = jnp.asarray([0.3, 7.0])
    res = minimize_scan(
        lambda p: jnp.sum(jnp.log(p["k"] / target) ** 2),
        {"k": jnp.ones(2)},
        steps=300,
        learning_rate=0.05,
    )
    np.testing.assert_allclose(res.params["k"], target, rtol=1e-3)
    assert res.losses.shape == (300,) and int(res.skipped) == 0


@pytest.mark.slow  # 29 s: one adam run per delay
def test_reoptimised_bandwidth_falls_with_the_delay(problem, plant):
    """The optimum of a delayed loop's bandwidth decreases as the delay grows."""
    taus = [0.02, 0.08]
    start = _pd(plant, 10.0, 1e-3)
    res = sweep.reoptimize_per_delay(problem, start, taus, steps=40)
    vmapped = np.asarray(res.params.Kp[:, 0])
    assert vmapped[0] > 1.3 * vmapped[1]
    assert np.all(res.best_loss < res.losses[:, 0])
    # the same optimisation alone, in the derivative-time variables (Kp, Td = Kv / Kp)
    d = problem.with_max_delay(0.08).with_delay(0.08)
    param = jdd.DerivativeTime()
    serial = minimize_scan(
        lambda v: d.loss(param.from_variables(start, v)),
        param.to_variables(start),
        steps=40,
        learning_rate=0.3,
    )
    np.testing.assert_allclose(vmapped[1], serial.params[0][0], rtol=1e-8)
    np.testing.assert_allclose(
        res.params.Kv[1, 0], serial.params[0][0] * serial.params[1][0], rtol=1e-8
    )


def test_bad_sweep_input_names_the_parameter(problem, plant):
    pd = _pd(plant, 30.0)
    with pytest.raises(ValueError, match="taus"):
        delay_sweep(problem, pd, [])
    with pytest.raises(ValueError, match="taus"):
        delay_sweep(problem, pd, [0.1, -0.2])
    with pytest.raises(ValueError, match="controller must be"):
        delay_sweep(problem, {"Kp": 1.0}, [0.1])
    with pytest.raises(ValueError, match="controllers must be a non-empty"):
        critical_delays(problem, [])
    with pytest.raises(ValueError, match="parametrization must be one of"):
        sweep.reoptimize_per_delay(problem, pd, [0.1], steps=1, parametrization="log")
