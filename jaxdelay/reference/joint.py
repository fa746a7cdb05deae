"""Joint-space references: steps and sinusoids (the inputs of the paper's Figs. 6 and 7)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxdelay.reference.base import AbstractReference
from jaxdelay.validate import check_finite, check_vector


def _vec(name, value, n=None):
    v = check_vector(name, value, n)
    check_finite(name, v)
    return v


class JointStep(AbstractReference):
    """q_r(t) = q_initial for t < t_step, q_final afterwards (q_r' = q_r'' = 0).

    Args:
        q_initial, q_final: ``(n,)`` [m or rad].  t_step: switching time [s].
    """

    q_initial: Array
    q_final: Array
    t_step: Array

    def __init__(self, q_initial, q_final, t_step=0.0):
        self.q_initial = _vec("q_initial", q_initial)
        self.q_final = _vec("q_final", q_final, self.q_initial.shape[0])
        self.t_step = jnp.asarray(t_step, dtype=self.q_initial.dtype)

    def position(self, t):
        return jnp.where(t >= self.t_step, self.q_final, self.q_initial)

    def jump_times(self):
        return self.t_step.reshape(1)


class JointSinusoid(AbstractReference):
    """q_r(t) = offset + amplitude sin(2 pi frequency t + phase), per joint.

    Args:
        offset, amplitude: ``(n,)`` [m or rad].  frequency: ``(n,)`` or scalar [Hz], >= 0.
        phase: ``(n,)`` or scalar [rad].
    """

    offset: Array
    amplitude: Array
    frequency: Array
    phase: Array

    def __init__(self, offset, amplitude, frequency, phase=0.0):
        self.offset = _vec("offset", offset)
        n = self.offset.shape[0]
        self.amplitude = _vec("amplitude", amplitude, n)
        self.frequency = _vec("frequency", jnp.broadcast_to(jnp.asarray(frequency, float), (n,)), n)
        self.phase = _vec("phase", jnp.broadcast_to(jnp.asarray(phase, float), (n,)), n)
        if bool(jnp.any(self.frequency < 0)):
            raise ValueError(f"frequency must be >= 0 [Hz]; got {self.frequency.tolist()}")

    def position(self, t):
        return self.offset + self.amplitude * jnp.sin(2 * jnp.pi * self.frequency * t + self.phase)
