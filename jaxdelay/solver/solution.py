"""Solution pytree and status codes of :func:`jaxdelay.solver.solve_dde`."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RESULTS", "Solution", "SolverFailedError", "diverged", "divergence_flags"]


class RESULTS:
    """Bit flags stored in :attr:`Solution.result` (``0`` means success).

    - ``SUCCESSFUL = 0``: every stored state is finite and the delay was in range.
    - ``DIVERGED = 1``: a non-finite state appeared; :attr:`Solution.divergence_time`
      is the first grid time at which it did.
    - ``DELAY_OUT_OF_RANGE = 2``: the (traced) delay was negative or larger than
      ``max_delay``; it was clipped to ``[0, max_delay]``, so the trajectory is the
      solution for the clipped delay, not the requested one.
    - ``BOUND_EXCEEDED = 4``: a state's largest component passed ``divergence_bound``
      (``max_i |x_i| > bound``) while still finite: divergence before overflow.
      :attr:`Solution.divergence_time` is the first grid time of either kind of divergence.

    Flags combine with bitwise or, e.g. ``3`` = both.
    """

    SUCCESSFUL = 0
    DIVERGED = 1
    DELAY_OUT_OF_RANGE = 2
    BOUND_EXCEEDED = 4

    @staticmethod
    def describe(code: int) -> str:
        """Human-readable description of a result code."""
        code = int(code)
        if code == 0:
            return "successful"
        parts = []
        if code & RESULTS.DIVERGED:
            parts.append("diverged (non-finite state)")
        if code & RESULTS.DELAY_OUT_OF_RANGE:
            parts.append("delay outside [0, max_delay] (clipped)")
        if code & RESULTS.BOUND_EXCEEDED:
            parts.append("diverged (state beyond divergence_bound)")
        return ", ".join(parts)


def diverged(x, bound) -> jax.Array:
    """True where the state ``x`` (last axis: components) is non-finite or has a component
    beyond ``bound`` in absolute value (the two kinds of divergence of :class:`RESULTS`)."""
    return ~jnp.all(jnp.isfinite(x), axis=-1) | (jnp.max(jnp.abs(x), axis=-1) > bound)


def divergence_flags(xs, bound) -> jax.Array:
    """The :class:`RESULTS` divergence flags of a trajectory ``xs`` ``(N+1, n)``: ``DIVERGED``
    if a state is non-finite, ``BOUND_EXCEEDED`` if a finite state passed ``bound``."""
    finite = jnp.all(jnp.isfinite(xs), axis=-1)
    beyond = finite & (jnp.max(jnp.abs(jnp.where(finite[:, None], xs, 0.0)), axis=-1) > bound)
    return jnp.where(jnp.all(finite), 0, RESULTS.DIVERGED) | jnp.where(
        jnp.any(beyond), RESULTS.BOUND_EXCEEDED, 0
    )


class SolverFailedError(RuntimeError):
    """Raised on the host by :meth:`Solution.raise_if_failed`."""


class Solution(eqx.Module):
    """Trajectory of a fixed-step DDE solve on the grid ``t0 + k h``, ``k = 0..N``.

    Attributes:
        ts: grid times, shape ``(N+1,)`` (time units of the vector field).
        xs: states on the grid, shape ``(N+1, n)``; ``xs[0]`` is ``history(t0)``.
        result: int32 bit flags, see :class:`RESULTS` (``0`` = success).
        divergence_time: first grid time at which a state was non-finite or beyond
            ``divergence_bound``; ``inf`` if never (always finite or ``inf``, never NaN).
        tau: the delay used (after clipping to ``[0, max_delay]``).
        dt: the step actually taken, ``(t1 - t0) / N`` with ``N = ceil((t1 - t0)/dt)``.

    Under ``jax.vmap`` every field gains the batch axes in front.
    """

    ts: jax.Array
    xs: jax.Array
    result: jax.Array
    divergence_time: jax.Array
    tau: jax.Array
    dt: float = eqx.field(static=True)

    @property
    def succeeded(self) -> jax.Array:
        """Boolean array (batched like ``result``): ``True`` where ``result == 0``."""
        return self.result == RESULTS.SUCCESSFUL

    def raise_if_failed(self) -> Solution:
        """On the host: raise :class:`SolverFailedError` if any solve failed.

        Must be called outside ``jit`` (it reads concrete values). Works on batched
        solutions (fails if any batch member failed). Returns ``self`` so it can be
        chained: ``sol = solve_dde(...).raise_if_failed()``.
        """
        result = np.asarray(self.result)
        if np.any(result != RESULTS.SUCCESSFUL):
            bad = np.flatnonzero(result.reshape(-1) != 0)
            first = int(bad[0])
            code = int(result.reshape(-1)[first])
            t_div = float(np.asarray(self.divergence_time).reshape(-1)[first])
            where = "" if result.ndim == 0 else f" ({bad.size} of {result.size} batch members)"
            raise SolverFailedError(
                f"solve_dde failed{where}: {RESULTS.describe(code)}; first diverged state "
                f"at t = {t_div} (inf = none)."
            )
        return self
