"""References q_r(t): a position function; velocity and acceleration by forward-mode autodiff."""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.control.base import ReferenceSample


class AbstractReference(eqx.Module):
    """A joint-space reference; subclasses define :meth:`position`."""

    @abc.abstractmethod
    def position(self, t: Array) -> Array:
        """q_r(t), ``(n,)`` [m or rad]."""

    def jump_times(self) -> Array:
        """Times [s] where q_r jumps, ``(J,)`` (none by default).

        The adaptive solver steps onto them and onto their propagation ``t_j + k tau``, so a
        step reference keeps the method's order; a subclass with jumps must list them here.
        """
        return jnp.zeros((0,), dtype=jnp.result_type(float))

    def __call__(self, t) -> ReferenceSample:
        """(q_r, q_r', q_r'') at time ``t`` [s]; derivatives by autodiff of :meth:`position`."""
        t = jnp.asarray(t, dtype=jnp.result_type(float))
        one = jnp.ones_like(t)

        def velocity(s):
            return jax.jvp(self.position, (s,), (one,))

        (q, qd), (_, qdd) = jax.jvp(velocity, (t,), (one,))
        return ReferenceSample(q, qd, qdd)
