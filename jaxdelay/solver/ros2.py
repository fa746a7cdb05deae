"""ROS2: two-stage, second-order, L-stable Rosenbrock (W-)method for stiff DDEs."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from .history import RingHistory
from .stepper import AbstractStepper, stage_delayed

__all__ = ["ROS2"]

_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


class ROS2(AbstractStepper):
    """Linearly implicit ROS2 of Verwer, Spee, Blom & Hundsdorfer (SISC 20, 1999).

    With ``W = I - gamma h J``, ``gamma = 1 + 1/sqrt(2)``::

        W k1 = f(t_k,     x_k,          x(t_k - tau))
        W k2 = f(t_k + h, x_k + h k1,   x(t_k + h - tau)) - 2 k1
        x_{k+1} = x_k + (3/2) h k1 + (1/2) h k2

    Order 2 for *any* matrix ``J`` (a W-method), so neglecting ``df/dt`` and the
    delayed argument's Jacobian does not lower the order. ``J`` is the exact Jacobian
    ``d f(t_k, z, x_d(z)) / dz`` at ``z = x_k`` by ``jax.jacfwd``, where ``x_d(z)``
    depends on ``z`` only when ``tau == 0`` (then ``J`` is the full Jacobian of the ODE
    ``f(t, x, x)``; for ``tau > 0`` the delayed argument is explicit). One LU
    factorisation per step, no iterations: fixed cost, reverse-mode friendly. Stability function
    ``R(z) = (1 + (1 - 2 gamma) z + (gamma^2 - 2 gamma + 1/2) z^2) / (1 - gamma z)^2``,
    A-stable with ``R(-inf) = 0`` (L-stable). Stage times ``c = (0, 1)``.

    With ``jacobian`` given (an ``(n, n)`` array, e.g. the Jacobian at a nominal point), ``J``
    is that fixed matrix instead: still order 2 (a W-method), and stable as long as ``J``
    captures the stiff modes; each step then costs two vector-field evaluations and one small
    LU, and reverse mode no longer differentiates a Jacobian. ``frozen=True`` takes that fixed
    ``J`` from the problem itself: ``d f(t0, z, x(t0 - tau)) / dz`` at ``z = x(t0)``, computed
    once per solve (:meth:`init`); ``solve_dde(method="ros2-frozen")`` is this stepper.

    Args:
        jacobian: a fixed ``(n, n)`` Jacobian, or ``None``.
        frozen: fix ``J`` at the initial state (exclusive with ``jacobian``).
    """

    order: ClassVar[int] = 2
    name: ClassVar[str] = "ros2"
    #: delayed states by linear interpolation: the Hermite cubic overshoots on stiff components
    linear_history: ClassVar[bool] = True
    jacobian: jax.Array | None = None
    frozen: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.frozen and self.jacobian is not None:
            raise ValueError("ROS2: give either jacobian= or frozen=True, not both")

    def init(self, vector_field, args, t0, x0, x0_delayed):
        if not self.frozen:
            return self
        jac = jax.jacfwd(lambda z: vector_field(t0, z, x0_delayed, args))(x0)
        return ROS2(jacobian=jac)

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
        xd1, w1 = stage_delayed(history, kf, 0.0, r, k - 1, x)
        f1 = vector_field(t, x, xd1, args)
        history = history.with_head_derivative(f1)

        def f_of_state(z):
            return vector_field(t, z, xd1 + w1 * (z - x), args)

        jac = jax.jacfwd(f_of_state)(x) if self.jacobian is None else self.jacobian
        n = x.shape[0]
        lu_piv = jsl.lu_factor(jnp.eye(n, dtype=x.dtype) - (_GAMMA * h) * jac)
        k1 = jsl.lu_solve(lu_piv, f1)
        x2 = x + h * k1
        xd2, _ = stage_delayed(history, kf, 1.0, r, k, x2)
        f2 = vector_field(t + h, x2, xd2, args)
        k2 = jsl.lu_solve(lu_piv, f2 - 2.0 * k1)
        x_new = x + (1.5 * h) * k1 + (0.5 * h) * k2
        return x_new, f1
