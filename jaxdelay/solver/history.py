"""Dense cubic-Hermite history of a fixed-step DDE solve, stored in a ring buffer.

The solver stores, for every grid point ``t_j = t0 + j h``, the state ``x_j`` and the
vector-field value ``f_j`` (the derivative from the right at ``t_j``). On the segment
``[t_j, t_{j+1}]`` the delayed state is the cubic Hermite interpolant

    p(theta) = h00 x_j + h10 h f_j + h01 x_{j+1} + h11 h f_{j+1},  theta = (s - t_j) / h,

which is O(h^4) accurate where the solution is C^4 on the segment, and which is a
smooth function of the query time ``s = t - tau``; hence d(solution)/d(tau) is nonzero
and correct (a delay rounded to the step grid would have zero gradient).

Only the last ``M = ceil(min(max_delay, t1 - t0) / h) + 3`` grid points are kept (slot
``j mod M``); the newest point is held outside the buffer (see :class:`RingHistory`). A delay
longer than the span ``t1 - t0`` reads only the past (every ``t - tau`` is before ``t0``), so the
buffer never holds more than the span.
Method-of-steps chunking was not chosen because it needs a static *lower* bound on the
delay (chunk length <= tau), while here tau is traced and may be smaller than dt.

Queries beyond the stored data (delay shorter than the step, ``0 < tau < h``)
-------------------------------------------------------------------------
For a stage at time ``t_i = t_k + c_i h``, the query ``s = t_i - tau`` may lie beyond the
last fully stored segment, whose right end is grid point ``K`` (``K = k - 1`` for the
first stage, whose derivative ``f_k`` is being computed; ``K = k`` for later stages).
The Hermite cubic of segment ``[K-1, K]`` is then extrapolated to ``s`` (at most two
steps ahead): O(h^4) accurate for a smooth solution, the same function of time for
every stage, so each stage sees ``f(t, X_i, E(t))`` with ``E = x(t - tau) + O(h^4)`` and
the stepper keeps its order (4 for RK4, 2 for ROS2; measured and tested). It is
continuous in tau (the extrapolant is the same polynomial as the interpolant of that
segment) and treats the delayed argument explicitly.

Linear interpolation (``linear=True``, used by the stiff ROS2)
-------------------------------------------------------------
For a stiff system the stored derivatives ``f_j`` of the fast components are large and
inaccurate (their transients last far less than a step), and the Hermite cubic built from them
overshoots between grid points. Read off the grid (``tau / h`` not an integer) and fed back
through a delayed velocity gain, that overshoot grows from one delay interval to the next, and
the discrete loop diverges at off-grid delays for any step size while on-grid delays and the
linearised loop are stable (a stiff motor under delayed velocity feedback:
``tests/test_closed_loop.py``). The linear interpolant is a convex combination of stored states
(no overshoot), O(h^2) like ROS2 itself, and still continuous in tau.

``tau == 0`` (exactly): the delayed state is the stage state itself, so the solve is
the underlying ODE method applied to ``x' = f(t, x, x)``, bit for bit, and the
Rosenbrock Jacobian includes the delayed argument. The limit ``tau -> 0+`` differs
from ``tau = 0`` by at most the discretisation error (O(h^4) RK4, O(h^2) ROS2).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = ["ConstantHistory", "RingHistory", "hermite"]


def hermite(theta, x0, f0, x1, f1, h):
    """Cubic Hermite polynomial through ``(0, x0, f0)`` and ``(h, x1, f1)`` at ``theta*h``.

    ``theta`` is a scalar (may lie outside ``[0, 1]``: extrapolation); ``x0, f0, x1, f1``
    have shape ``(n,)``; ``h`` is the segment length. Returns shape ``(n,)``.
    """
    om = 1.0 - theta
    h00 = (1.0 + 2.0 * theta) * om * om
    h10 = theta * om * om
    h01 = theta * theta * (3.0 - 2.0 * theta)
    h11 = theta * theta * (theta - 1.0)
    return h00 * x0 + (h * h10) * f0 + h01 * x1 + (h * h11) * f1


class ConstantHistory(eqx.Module):
    """History ``x(t) = value`` for ``t <= t0``; ``value`` has shape ``(n,)``."""

    value: jax.Array

    def __call__(self, t):
        del t
        return self.value


class RingHistory(eqx.Module):
    """Ring buffer of grid states and derivatives, the newest grid point, and the past.

    Attributes:
        xb: states, shape ``(M, n)``; grid index ``j`` lives in slot ``j mod M``.
        fb: vector-field values at the same grid points, shape ``(M, n)``.
        head: int32 scalar ``k``, the newest grid point, held outside the buffer.
        x_head: ``x_k``, shape ``(n,)``.
        f_head: ``f_k``, shape ``(n,)`` (only meaningful after the first stage).
        past: callable ``t -> x`` (shape ``(n,)``) for ``t <= t0``.
        t0, h: grid origin and step (static floats).

    The buffer holds grid points ``< head``; ``head`` itself is read from
    ``x_head, f_head``. The driver writes grid point ``k - 1`` into the buffer at the
    START of step ``k`` (:meth:`push`), so that every read of the step comes after the
    only write: XLA then updates the carried buffer in place instead of copying it.
    """

    xb: jax.Array
    fb: jax.Array
    head: jax.Array
    x_head: jax.Array
    f_head: jax.Array
    past: Callable
    t0: float = eqx.field(static=True)
    h: float = eqx.field(static=True)
    #: linear instead of cubic-Hermite interpolation (see the module docstring)
    linear: bool = eqx.field(static=True, default=False)

    @property
    def size(self) -> int:
        return self.xb.shape[0]

    @staticmethod
    def push(xb, fb, index, x, f):
        """Return buffers with grid point ``index`` (``x, f`` shape ``(n,)``) stored."""
        slot = jnp.mod(index, xb.shape[0])
        xb = jax.lax.dynamic_update_index_in_dim(xb, x, slot, 0)
        fb = jax.lax.dynamic_update_index_in_dim(fb, f, slot, 0)
        # keep XLA from fusing the in-place update into the gathers that read it (that
        # fusion reads the pre-update buffer and forces a full copy every step)
        return jax.lax.optimization_barrier((xb, fb))

    def with_head_derivative(self, f) -> RingHistory:
        """The same history with ``f_head = f`` (the first-stage derivative)."""
        return eqx.tree_at(lambda r: r.f_head, self, f)

    def delayed(self, u, known_end, u_stage, x_stage):
        """Delayed state at grid coordinate ``u = (t_i - tau - t0) / h``.

        Args:
            u: scalar query coordinate (units of steps, from ``t0``).
            known_end: int, last grid index ``K`` whose state AND derivative are stored.
            u_stage: scalar grid coordinate of the current stage time (``> known_end``);
                ``u == u_stage`` exactly when ``tau == 0``.
            x_stage: stage value at ``u_stage``, shape ``(n,)``.

        Returns:
            ``(x_d, w)``: the delayed state, shape ``(n,)``, and ``d x_d / d x_stage``
            (``1`` when ``tau == 0``, else ``0``).
        """
        m = self.size
        dtype = self.xb.dtype
        # segment [j, j+1] (extrapolated past its right end when u > known_end)
        j = jnp.floor(u).astype(jnp.int32)
        j = jnp.clip(j, known_end - (m - 2), known_end - 1)
        i0 = jnp.mod(j, m)
        i1 = jnp.mod(j + 1, m)
        x0, f0 = self.xb[i0], self.fb[i0]
        at_head = j + 1 == self.head
        x1 = jnp.where(at_head, self.x_head, self.xb[i1])
        f1 = jnp.where(at_head, self.f_head, self.fb[i1])

        def base(v):
            # the past for s <= t0 (argument clamped so the unused branch stays finite)
            x_past = jnp.asarray(self.past(self.t0 + jnp.minimum(v, 0.0) * self.h), dtype)
            if self.linear:
                x_seg = x0 + (v - j) * (x1 - x0)
            else:
                x_seg = hermite(v - j, x0, f0, x1, f1, self.h)
            return jnp.where(v <= 0.0, x_past, x_seg)

        x_d = base(u)
        # tau == 0: the delayed state IS the stage state (exactly the ODE x' = f(t, x, x));
        # the added zero carries the correct derivative -x'(t) with respect to tau.
        no_delay = u == u_stage
        x_d = jnp.where(no_delay, x_stage + (x_d - base(u_stage)), x_d)
        weight = jnp.where(no_delay, 1.0, 0.0).astype(dtype)
        return x_d, weight
