"""The dense history of an adaptive DDE solve: a ring buffer of the last accepted steps.

Each accepted step ``[t_j, t_j + h_j]`` is stored with its dense output (Rodas4's continuous
extension: ``x_j``, ``x_{j+1}`` and two more vectors, see :mod:`jaxdelay.solver.rodas4`), so the
delayed state ``x(s)`` at any ``s`` in the stored window is a cubic of order-3 accuracy, the
same function the solver integrated with. Only the last ``M`` steps are kept (logical step
``l`` lives in slot ``l mod M``); a query older than the window sets an overflow flag (the
solver then reports :attr:`RESULTS.HISTORY_OVERFLOW`) instead of returning a wrong value.
Queries at or before the initial time come from the user's past function.

Finding the step that holds ``s`` is one vectorised count of the stored start times ``<= s``
(cheaper to compile and, for ``M`` in the hundreds, to run than a search loop).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .rodas4 import dense_output

__all__ = ["StepHistory"]


class StepHistory(eqx.Module):
    """Ring buffer of accepted steps (times, sizes and dense-output vectors).

    Attributes:
        t_start, h: ``(M,)`` start times and sizes of the stored steps.
        x0, x1, k1, k2: ``(M, n)`` the dense output of each stored step.
        count: int32, number of steps pushed so far (the newest is ``count - 1``).
    """

    t_start: jax.Array
    h: jax.Array
    x0: jax.Array
    x1: jax.Array
    k1: jax.Array
    k2: jax.Array
    count: jax.Array

    @classmethod
    def empty(cls, size: int, n: int, dtype) -> StepHistory:
        zeros = jnp.zeros((size, n), dtype)
        return cls(
            t_start=jnp.full((size,), jnp.inf, dtype),
            h=jnp.ones((size,), dtype),
            x0=zeros,
            x1=zeros,
            k1=zeros,
            k2=zeros,
            count=jnp.asarray(0, jnp.int32),
        )

    @property
    def size(self) -> int:
        return self.t_start.shape[0]

    def push(self, pred, t, h, x0, x1, k1, k2) -> StepHistory:
        """Store one step where ``pred`` is true (an accepted step); otherwise unchanged."""
        slot = jnp.mod(self.count, self.size)

        def put(buf, value):
            return buf.at[slot].set(jnp.where(pred, value, buf[slot]))

        return StepHistory(
            t_start=put(self.t_start, t),
            h=put(self.h, h),
            x0=put(self.x0, x0),
            x1=put(self.x1, x1),
            k1=put(self.k1, k1),
            k2=put(self.k2, k2),
            count=self.count + pred.astype(jnp.int32),
        )

    def __call__(self, s, past: Callable, t0: float):
        """``(x(s), overflow)``: the delayed state at time ``s`` and whether it was lost."""
        m = self.size
        first = jnp.maximum(self.count - m, 0)
        # the stored steps are the window [first, count - 1] (unused slots hold t_start = inf),
        # so the number of stored steps starting at or before s locates the step holding s:
        # one vectorised comparison instead of a search loop
        below = jnp.sum(self.t_start <= s).astype(jnp.int32)
        logical = first + jnp.maximum(below - 1, 0)
        slot = jax.lax.rem(logical, jnp.int32(m))
        in_past = (s <= t0) | (self.count == 0)
        # theta is in [0, 1] by construction; not clipped, since a clip's derivative at a step
        # boundary (where breakpoints put the queries) is halved. Zero in the unused branch, so
        # no inf or NaN reaches the gradient through the where below.
        theta = jnp.where(in_past, 0.0, (s - self.t_start[slot]) / self.h[slot])
        x_seg = dense_output(theta, self.x0[slot], self.x1[slot], self.k1[slot], self.k2[slot])
        dtype = self.x0.dtype
        # the past for s <= t0 (argument clamped so the unused branch stays finite)
        x_past = jnp.asarray(past(jnp.minimum(s, t0)), dtype)
        overflow = ~in_past & (below == 0)
        return jnp.where(in_past, x_past, x_seg), overflow
