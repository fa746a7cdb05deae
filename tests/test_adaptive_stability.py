"""No spurious instability (issue 9, item 3): on the paper's delayed PD loop the adaptive solver
never diverges where the linearised loop is stable, and shows the growth where it is not.

Truth: the spectral abscissa sigma(tau) of the loop linearised at rest on q0 (characteristic
roots, jaxdelay.stability; checked against published roots and scipy elsewhere). A simulated
step response then grows between two late windows by about exp(sigma * gap) (the small-signal
regime: 1 % of the amplitudes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
from jaxdelay.control import DelayedPD
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.stability import spectral_abscissa

T1 = 6.0
EARLY, LATE = (2.0, 3.0), (5.0, 6.0)  # windows whose peak velocities are compared
GAP = LATE[0] - EARLY[0]


def growth_and_abscissa(kv_ratio, taus, max_steps=65536):
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    nvce = plant.motors.back_emf_gain()
    pd = DelayedPD(5.0 * nvce, kv_ratio * nvce)
    amp = 0.01 * jnp.asarray(AMPLITUDE)
    ref = jd.reference.JointStep(q0, q0 + amp, 0.1)
    lin = jd.linearize(jd.ClosedLoop(plant, pd, ref))
    ts = jnp.linspace(0.0, T1, 601)

    @jax.jit
    @jax.vmap
    def run(tau):
        sim = jd.simulate(plant, pd, ref, tau, T1, rtol=1e-5, atol=1e-10, saveat=ts,
                          max_steps=max_steps, throw=False)  # fmt: skip
        speed = jnp.max(jnp.abs(sim.qd / amp), axis=1)
        early = jnp.max(jnp.where((ts >= EARLY[0]) & (ts <= EARLY[1]), speed, 0.0))
        late = jnp.max(jnp.where((ts >= LATE[0]) & (ts <= LATE[1]), speed, 0.0))
        return late / early, late / jnp.max(speed), sim.result

    growth, relative, result = run(taus)
    sigma = jax.vmap(lambda tau: spectral_abscissa(lin.A0, lin.A1, tau))(taus)
    return np.asarray(growth), np.asarray(relative), np.asarray(result), np.asarray(sigma)


def check(growth, relative, result, sigma, taus):
    """``growth``: late / early window peak speed; ``relative``: late peak / overall peak."""
    for g, rel, r, s, tau in zip(growth, relative, result, sigma, taus, strict=True):
        where = f"tau = {tau:.4f} s, sigma = {s:.3f} 1/s, growth {g:.3g}, late/peak {rel:.3g}"
        if s < 0:
            assert r == 0, (
                f"solver failed ({jd.RESULTS.describe(int(r))}) on a stable loop: {where}"
            )
        if s < -0.1:
            # a well-damped response may sit at the tolerance's noise floor in both windows, so
            # it is compared with its own transient: the late motion stays below the step's
            assert rel < 1.0 and (s > -0.5 or rel < 0.1), f"a stable loop grew: {where}"
        if s > 0.1:
            assert g > 1.0 or r != 0, f"an unstable loop looked stable: {where}"
        if s > 0.1 and r == 0:
            # small-signal growth follows the rightmost root (others add a bounded factor; a
            # well-damped response decays into the tolerance's noise floor, so only growth is
            # compared quantitatively)
            assert np.log(g) > 0.3 * s * GAP, where


@pytest.mark.parametrize("kv_ratio", [pytest.param(1e-3, marks=pytest.mark.slow), 0.5])
def test_stability_agrees_with_the_spectrum_at_a_few_delays(kv_ratio):
    taus = np.array([0.0, 0.0123, 0.31, 0.3777])
    check(*growth_and_abscissa(kv_ratio, jnp.asarray(taus)), taus)


@pytest.mark.slow
@pytest.mark.parametrize("kv_ratio", [1e-3, 0.5])
def test_stability_agrees_with_the_spectrum_at_50_delays(kv_ratio):
    taus = np.linspace(0.0, 0.4, 50)
    # at tau ~ 8 ms with Kv = 0.5 N_v C_E about 24 000 step attempts: the neutral-like velocity
    # loop re-creates a layer at the tolerance level at each of the ~1500 echoes
    out = growth_and_abscissa(kv_ratio, jnp.asarray(taus), max_steps=32768)
    check(*out, taus)
    sigma = out[-1]
    assert np.any(sigma > 0.1) and np.any(sigma < -0.1)  # both regimes were exercised
