"""Design metrics and losses of the delayed PD: gradients against finite differences, learning on a
one-joint plant with a known optimum interval, and the stability terms against their definitions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plants import slide as one_joint_slide

from jaxdelay.design import learn_pd_gains, pd_design
from jaxdelay.loop.linearization import linearize
from jaxdelay.optimize import minimize
from jaxdelay.reference import JointStep
from jaxdelay.stability import spectral_abscissa


@pytest.fixture(scope="module")
def slide():
    return one_joint_slide()


def _design(plant, **kw):
    ref = JointStep([0.0], [0.01], 0.1)
    return pd_design(plant, ref, 0.05, 1.0, 2e-3, 0.01, x0=jnp.zeros(2), **kw)


@pytest.fixture(scope="module")
def kp_grid(slide):
    """Brute force, independent of any gradient: the PD loss with Kv = 0 on a dense grid of the
    bandwidth Kp / (N_v C_E) in [1, 80] rad/s (3.7 % spacing); ``(bandwidths, losses)``."""
    design, unit = _design(slide), slide.motors.back_emf_gain()
    bw = np.geomspace(1.0, 80.0, 120)
    loss = jax.jit(jax.vmap(lambda b: design.loss({"Kp": b * unit, "Kv": 0.0 * unit})))
    return bw, np.asarray(loss(jnp.asarray(bw)[:, None]))


def test_adam_finds_the_grid_optimum_of_the_bandwidth(slide, kp_grid):
    """With tau = 0.05 s the loop has an interior optimum bandwidth (a larger Kp rings)."""
    bw, losses = kp_grid
    i = int(np.argmin(losses))
    assert 0 < i < len(bw) - 1  # interior, not at the grid's edge
    design, unit = _design(slide), slide.motors.back_emf_gain()
    res = minimize(
        lambda p: design.loss({"Kp": p["bw"] * unit, "Kv": 0.0 * unit}),
        {"bw": jnp.asarray([2.0])},
        learning_rate=0.2,
        max_steps=100,
        patience=15,
        rtol=1e-6,
        progress=False,
    )
    np.testing.assert_allclose(float(res.params["bw"][0]), bw[i], rtol=0.05)
    np.testing.assert_allclose(res.best_loss, losses[i], rtol=2e-3)


@pytest.mark.slow  # 14 s on the deprecated dict layer; the typed learn: test_design_problem
def test_learning_reduces_tracking_loss_and_keeps_gains_positive(slide, kp_grid):
    design = _design(slide)
    res = learn_pd_gains(
        design,
        {"Kp": [1.0], "Kv": [1e-3]},
        learning_rate=0.2,
        max_steps=60,
        patience=15,
        progress=False,
    )
    assert res.best_loss < 0.5 * float(res.losses[0])
    # learning Kp and Kv together does at least as well as the best Kv = 0 PD of the grid
    assert res.best_loss <= 1.001 * float(np.min(kp_grid[1]))
    assert np.all(np.asarray(res.params["Kp"]) > 0) and np.all(np.asarray(res.params["Kv"]) > 0)


def _fd(f, gains, key, h=1e-5):
    """Central difference of f with respect to log(gains[key]) (relative step h)."""
    up = {**gains, key: gains[key] * jnp.exp(h)}
    dn = {**gains, key: gains[key] * jnp.exp(-h)}
    return (float(f(up)) - float(f(dn))) / (2 * h)


@pytest.mark.parametrize(
    "weights",
    [
        {"tracking": 1.0, "effort": 0.3},
        # the other terms in the slow run (20-26 s each); the default run keeps the abscissa
        # hinge's gradient against finite differences in test_design_problem (the PID design)
        pytest.param({"voltage": 1.0}, marks=pytest.mark.slow),
        pytest.param({"abscissa": 1.0}, marks=pytest.mark.slow),
        pytest.param({"theorem1": 1.0}, marks=pytest.mark.slow),
    ],
)
def test_each_loss_term_gradient_matches_finite_differences(slide, weights):
    # u_max below the step's initial voltage so the voltage term is active; a 50 1/s abscissa
    # target and a 1 s Theorem-1 horizon so the hinge terms are active too
    design = _design(slide, weights=weights, u_max=0.005, abscissa_target=50.0, t_final=1e-3)
    gains = {"Kp": jnp.asarray([2.0]), "Kv": jnp.asarray([0.01])}
    assert float(design.loss(gains)) > 0
    grad = jax.grad(design.loss)(gains)
    for key in ("Kp", "Kv"):
        fd = _fd(design.loss, gains, key)
        ad = float(grad[key][0] * gains[key][0])  # d/dlog
        np.testing.assert_allclose(ad, fd, rtol=2e-4, atol=1e-9 * abs(float(design.loss(gains))))


@pytest.mark.slow  # 23 s; the typed layer's metrics: test_design_problem
def test_stability_metrics_match_their_definitions(slide):
    design = _design(slide, alpha=1.0, beta=3.0, t_final=0.0)
    gains = {"Kp": jnp.asarray([2.0]), "Kv": jnp.asarray([0.01])}
    m = design.metrics(gains)
    lin = linearize(design.loop(gains))
    np.testing.assert_allclose(m["abscissa"], spectral_abscissa(lin.A0, lin.A1, 0.05), rtol=1e-12)
    # Pi = A0^T + A0 + A1^T A1 + I (the theorem's form), horizon = ln(beta/(alpha(1+tau)))/lambda
    Pi = lin.A0.T + lin.A0 + lin.A1.T @ lin.A1 + np.eye(2)
    lam = np.linalg.eigvalsh(np.asarray(Pi)).max()
    np.testing.assert_allclose(m["theorem1_lambda_max"], lam, rtol=1e-10)
    np.testing.assert_allclose(m["theorem1_horizon"], np.log(3 / 1.05) / lam, rtol=1e-10)
    assert m["tracking"].shape == (1,) and not bool(m["failed"])
    assert bool(m["stable"]) == (float(m["abscissa"]) < 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"weights": {"trackin": 1.0}}, "unknown loss terms"),
        ({"weights": {"tracking": -1.0}}, "weights"),
        ({"weights": {"tracking": 0.0}}, "at least one weight"),
        ({"u_max": 0.0}, "u_max"),
        ({"max_delay": 0.01}, "max_delay"),
    ],
)
def test_bad_design_input_names_the_parameter(slide, kwargs, match):
    with pytest.raises(ValueError, match=match):
        _design(slide, **kwargs)
    with pytest.raises(ValueError, match="tau"):
        pd_design(slide, JointStep([0.0], [0.01]), -0.1, 1.0, 1e-3, 0.01)
