"""Objectives against closed-form integrals."""

import jax.numpy as jnp
import numpy as np

from jaxdelay.design.objectives import control_effort, tracking_error, voltage_excess
from jaxdelay.loop.closed_loop import Simulation


def _sim(ts, error, u):
    z = jnp.zeros((ts.shape[0], 0))
    zero = jnp.zeros_like(error)
    return Simulation(
        ts, -error, zero, zero, zero, u, z, jnp.int32(0), jnp.inf, jnp.asarray(0.0), 0, 0
    )


def test_objectives_closed_forms():
    ts = jnp.linspace(0.0, 2.0, 4001)
    error = jnp.stack([0.1 * jnp.sin(jnp.pi * ts), 0.02 * ts], axis=1)
    u = jnp.stack([3.0 * jnp.cos(jnp.pi * ts), jnp.full_like(ts, 0.5)], axis=1)
    sim = _sim(ts, error, u)
    # (1/2) int_0^2 sin^2(pi t) dt = 1/2 ; (1/2) int_0^2 (t/2)^2 dt = 1/3
    np.testing.assert_allclose(
        tracking_error(sim, jnp.asarray([0.1, 0.04])), [0.5, 1 / 3], rtol=1e-6
    )
    np.testing.assert_allclose(control_effort(sim, 3.0), [0.5, 1 / 36], rtol=1e-6)
    # |3 cos| - 2 > 0 where |cos| > 2/3: mean of (3|cos(pi t)| - 2)^2 over the set
    th = np.arccos(2 / 3)
    exact = (2 / np.pi) * (9 * (th / 2 + np.sin(2 * th) / 4) - 12 * np.sin(th) + 4 * th)
    np.testing.assert_allclose(voltage_excess(sim, 2.0), [exact, 0.0], rtol=1e-5, atol=1e-12)
