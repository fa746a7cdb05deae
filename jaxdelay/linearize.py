r"""Linearisation of the delayed closed loop by forward-mode autodiff: the paper's eqs. (12)-(13).

The loop of :class:`jaxdelay.ClosedLoop` is ``y'(t) = F(t, y(t), y(t - tau))`` with
``y = (x, z)``: the plant state ``x = (q_1, q_1', ..., q_n, q_n')`` of eq. (10) and the
controller's internal state ``z``. Around a nominal point ``(t*, y*, y_d*)`` the first-order
Taylor expansion is

.. math:: \delta y'(t) = A_{L0}\, \delta y(t) + A_{L1}\, \delta y(t - \tau) + r,
   \qquad A_{L0} = \partial F / \partial y, \quad A_{L1} = \partial F / \partial y_d,

with ``r = F(t*, y*, y_d*)`` (zero at an equilibrium), i.e. system (21) of the paper with
``A_L = (A_L0, A_L1)`` of eq. (13). The plant's input matrix ``B_L = df/du`` at the nominal
state and voltage is returned as well. Everything is one ``jax.jacfwd``; nothing is derived by
hand per robot or controller.

The paper obtains eq. (12) by a Taylor expansion of eq. (10) "around the nominal point" with the
deviation ``q(t) - q(t - tau)``; the matrices here are the exact Jacobians of the model the
library simulates (the nonlinear coupling of eq. 11 included), so they can be compared with the
printed ones (:func:`jaxdelay.stability.paper_matrices`) entry by entry.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.closed_loop import ClosedLoop
from jaxdelay.model.plant import join_state

__all__ = ["Linearization", "linearize", "nominal_state"]


class Linearization(eqx.Module):
    """The loop linearised at one nominal point (eqs. 12-13), for system (21).

    Attributes:
        A0: ``(m, m)`` A_L0 = dF/dy(t) [1/s], m = 2n + (controller state size).
        A1: ``(m, m)`` A_L1 = dF/dy(t - tau) [1/s].
        B: ``(2n, n)`` B_L = df/du of the plant at the nominal state and voltage
            [(m/s^2 or rad/s^2) per V in the velocity rows].
        t: nominal time [s].  y: ``(m,)`` nominal y(t).  y_delayed: ``(m,)`` nominal y(t - tau).
        u: ``(n,)`` nominal voltages [V].
        residual: ``(m,)`` F(t, y, y_delayed); zero iff the nominal point is an equilibrium
            (e.g. nonzero under gravity with a PD law that has no gravity term).
        n: number of joints (static).
    """

    A0: Array
    A1: Array
    B: Array
    t: Array
    y: Array
    y_delayed: Array
    u: Array
    residual: Array
    n: int = eqx.field(static=True)

    @property
    def size(self) -> int:
        """Length m of the loop state y = (x, z)."""
        return self.A0.shape[0]

    @property
    def plant_block(self) -> tuple[Array, Array]:
        """The ``(2n, 2n)`` blocks of A0 and A1 acting on the plant state x (z held fixed)."""
        k = 2 * self.n
        return self.A0[:k, :k], self.A1[:k, :k]


def nominal_state(loop: ClosedLoop, t=0.0) -> Array:
    """y = (x, z) at rest on the reference at time ``t``: x = (q_r(t), 0), z = 0; ``(m,)``."""
    q_r = loop.reference(t).q
    x = join_state(q_r, jnp.zeros_like(q_r))
    return jnp.concatenate([x, jnp.zeros(loop.controller.state_size, dtype=x.dtype)])


def _check_point(name, value, m):
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    if arr.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},) = the loop state (x, z); got {arr.shape}")
    if not isinstance(arr, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(arr))):
        raise ValueError(f"{name} must have only finite entries")
    return arr


@eqx.filter_jit
def _linearize(loop: ClosedLoop, t, y, y_delayed):
    A0, A1 = jax.jacfwd(loop, argnums=(1, 2))(t, y, y_delayed)
    u, _ = loop.inputs(t, y, y_delayed)
    x = y[: 2 * loop.plant.n]
    B = jax.jacfwd(loop.plant, argnums=1)(x, u)
    return A0, A1, B, u, loop(t, y, y_delayed)


def linearize(loop: ClosedLoop, t=0.0, y=None, y_delayed=None) -> Linearization:
    """A_L0, A_L1, B_L of eqs. (12)-(13) at a nominal point, by ``jax.jacfwd``.

    Args:
        loop: the closed loop (plant + controller + reference), see :class:`jaxdelay.ClosedLoop`.
        t: nominal time [s] (the reference is evaluated there).
        y: ``(m,)`` nominal loop state y = (x, z); default: at rest on the reference at ``t``
            (:func:`nominal_state`).
        y_delayed: ``(m,)`` nominal delayed state y(t - tau); default ``y`` (a steady point).

    Returns:
        :class:`Linearization`. Works under ``jit``/``vmap``/``grad`` (the loop's gains are
        pytree leaves, so ``jax.grad`` of a function of ``A0, A1`` reaches them).
    """
    if not isinstance(loop, ClosedLoop):
        raise ValueError(f"loop must be a jaxdelay.ClosedLoop; got {type(loop).__name__}")
    t = jnp.asarray(t, dtype=jnp.result_type(float))
    if t.shape != ():
        raise ValueError(f"t must be a scalar time [s]; got shape {t.shape}")
    m = loop.size
    y = nominal_state(loop, t) if y is None else _check_point("y", y, m)
    y_delayed = y if y_delayed is None else _check_point("y_delayed", y_delayed, m)
    A0, A1, B, u, r = _linearize(loop, t, y, y_delayed)
    return Linearization(A0, A1, B, t, y, y_delayed, u, r, loop.plant.n)
