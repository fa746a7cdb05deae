"""Differentiable design objectives computed from a :class:`jaxdelay.Simulation`.

All are time averages over the simulated interval [0, T] by the trapezoidal rule on the
solver's grid, so they are dimensionless once normalised and comparable across horizons.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxdelay.loop.closed_loop import Simulation

__all__ = ["control_effort", "tracking_error", "voltage_excess"]


def _time_average(ts: Array, values: Array) -> Array:
    """(1/T) int_0^T values dt per column, trapezoidal rule; ``values`` ``(N+1, n)``."""
    dt = jnp.diff(ts)[:, None]
    return jnp.sum(0.5 * (values[1:] + values[:-1]) * dt, axis=0) / (ts[-1] - ts[0])


def tracking_error(sim: Simulation, scale) -> Array:
    """Per-joint normalised integrated squared error (1/T) int ((q_ref - q) / scale)^2 dt ``(n,)``.

    ``scale`` ``(n,)`` or scalar: the joint's reference amplitude [m or rad]; the result is
    dimensionless (1 = an error as large as the amplitude, all the time).
    """
    return _time_average(sim.ts, (sim.error / scale) ** 2)


def control_effort(sim: Simulation, u_scale) -> Array:
    """Per-joint mean squared voltage (1/T) int (u / u_scale)^2 dt ``(n,)``, dimensionless."""
    return _time_average(sim.ts, (sim.u / u_scale) ** 2)


def voltage_excess(sim: Simulation, u_max) -> Array:
    """Per-joint mean squared excess over the limit, (1/T) int max(|u| - u_max, 0)^2 dt [V^2]."""
    return _time_average(sim.ts, jnp.maximum(jnp.abs(sim.u) - u_max, 0.0) ** 2)
