"""Abstract fixed-step DDE stepper interface."""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax

from .history import RingHistory

__all__ = ["AbstractStepper"]


class AbstractStepper(eqx.Module):
    """One step ``x_k -> x_{k+1}`` of ``x'(t) = f(t, x(t), x(t - tau), args)``.

    Subclasses implement :meth:`step`. A step must (1) compute the first-stage
    derivative ``f_k = f(t_k, x_k, x(t_k - tau))``, (2) give it to the history
    (:meth:`RingHistory.with_head_derivative`) before any later stage reads it, (3)
    obtain every delayed value from :meth:`RingHistory.delayed`, and (4) return it.
    """

    order: ClassVar[int]
    name: ClassVar[str]
    #: read the delayed state by linear (True) or cubic-Hermite (False) interpolation
    linear_history: ClassVar[bool] = False

    def init(self, vector_field: Callable, args, t0, x0: jax.Array, x0_delayed: jax.Array):
        """The stepper to use for this solve, given the problem at its start (traced).

        Called once per solve, inside the compiled function, with ``x0 = x(t0)`` and
        ``x0_delayed = x(t0 - tau)``. The default returns ``self``; a stepper that fixes
        something from the initial state (e.g. :class:`ROS2` with ``frozen=True`` fixes its
        Jacobian) returns a configured copy.
        """
        return self

    @abc.abstractmethod
    def step(
        self,
        vector_field: Callable,
        args,
        k: jax.Array,
        t0: float,
        h: float,
        r: jax.Array,
        x: jax.Array,
        history: RingHistory,
    ) -> tuple[jax.Array, jax.Array]:
        """Advance one step.

        Args:
            vector_field: ``f(t, x, x_delayed, args) -> (n,)``.
            args: pytree passed to ``vector_field``.
            k: int32 scalar, index of the current grid point ``t_k = t0 + k h``.
            t0, h: grid origin and step length (static floats).
            r: scalar ``tau / h`` (delay in units of steps).
            x: state ``x_k``, shape ``(n,)``.
            history: grid points ``< k`` in the buffer, ``x_k`` as its head.

        Returns:
            ``(x_{k+1}, f_k)``, shapes ``(n,)``.
        """


def stage_delayed(history: RingHistory, kf, c, r, known_end, x_stage):
    """Delayed value for the stage at ``t_k + c h`` (``kf`` = float ``k``).

    ``r``: the delay in steps, a scalar, or for a time-varying delay a callable ``u -> tau / h``
    of the stage's grid coordinate ``u``, so that each stage reads its own ``t - tau(t)``.
    """
    u_stage = kf + c
    if callable(r):
        r = r(u_stage)
    return history.delayed(u_stage - r, known_end, u_stage, x_stage)
