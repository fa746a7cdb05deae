"""Classical explicit Runge-Kutta 4 for delay differential equations."""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import jax

from .history import RingHistory
from .stepper import AbstractStepper, stage_delayed

__all__ = ["RK4"]


class RK4(AbstractStepper):
    """Classical RK4 (order 4, explicit; not for stiff problems).

    Stages at ``c = (0, 1/2, 1/2, 1)``; each stage's delayed value
    ``x(t_k + c_i h - tau)`` is read from the cubic-Hermite history (O(h^4)), so the
    global error is O(h^4) where the solution is smooth (delay on the step grid, or a
    history that joins the solution smoothly). A derivative jump of the solution
    inside a step (breakpoints ``t0 + m tau`` off the grid) reduces it: the jump of
    ``x'`` at ``t0`` propagates to a kink of the integrand at ``t0 + tau``, giving O(h^2).
    Stability region: the RK4 polynomial, real interval about ``[-2.785, 0]``.
    """

    order: ClassVar[int] = 4
    name: ClassVar[str] = "rk4"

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
        kf = k.astype(x.dtype)
        t = t0 + kf * h
        xd1, _ = stage_delayed(history, kf, 0.0, r, k - 1, x)
        k1 = vector_field(t, x, xd1, args)
        history = history.with_head_derivative(k1)
        x2 = x + (0.5 * h) * k1
        xd2, _ = stage_delayed(history, kf, 0.5, r, k, x2)
        k2 = vector_field(t + 0.5 * h, x2, xd2, args)
        x3 = x + (0.5 * h) * k2
        xd3, _ = stage_delayed(history, kf, 0.5, r, k, x3)
        k3 = vector_field(t + 0.5 * h, x3, xd3, args)
        x4 = x + h * k3
        xd4, _ = stage_delayed(history, kf, 1.0, r, k, x4)
        k4 = vector_field(t + h, x4, xd4, args)
        x_new = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x_new, k1
