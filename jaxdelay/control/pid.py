"""PID on the motor voltages with back-calculation anti-windup (the paper's baseline)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxdelay.control.base import (
    AbstractController,
    ReferenceSample,
    check_gain,
    check_limit,
    gain_count,
    saturate,
)
from jaxdelay.control.gravity import GravityCompensation, check_gravity, gravity_voltage


class DelayedPID(AbstractController):
    """u = sat(v), v = Kp e + Ki z + Kv e' + U_g, z' = e + Kaw (u - v), e = q_r - q(t - tau).

    The integrator state z (one per joint) is the controller's own and is not delayed. The
    back-calculation term bleeds the integrator while the voltage saturates (Astrom & Hagglund);
    without ``u_max`` it vanishes and z is the plain integral of the error.

    The integrator alone removes a constant gravity offset (z* = U_g(q_r) / Ki); ``gravity``
    supplies U_g directly, from the reference q_r(t) or the delayed measurement q(t - tau), so
    the integrator only has to absorb the model's error (see :mod:`jaxdelay.control.gravity`).

    Args:
        Kp [V/m or V/rad], Ki [V/(m s) or V/(rad s)], Kv [V s/m or V s/rad]: ``(n,)`` or scalars,
            >= 0.
        u_max: optional voltage limit per joint [V].
        Kaw: anti-windup gain [m/V or rad/V], >= 0 (default: 1/Kp where Kp > 0, i.e.
            tracking time Kp/Ki).
        gravity: optional :class:`~jaxdelay.control.GravityCompensation` (default none).
    """

    Kp: Array
    Ki: Array
    Kv: Array
    u_max: Array | None
    Kaw: Array
    gravity: GravityCompensation | None

    def __init__(self, Kp, Ki, Kv, u_max=None, Kaw=None, *, gravity=None):
        n = gain_count(Kp, Ki, Kv)
        if n == 1 and isinstance(gravity, GravityCompensation):
            n = gravity.n  # scalar gains broadcast to the model's joints
        self.Kp = check_gain("Kp", Kp, n)
        self.Ki = check_gain("Ki", Ki, n)
        self.Kv = check_gain("Kv", Kv, n)
        self.u_max = check_limit("u_max", u_max, n)
        if Kaw is None:
            self.Kaw = jnp.where(self.Kp > 0, 1.0 / jnp.where(self.Kp > 0, self.Kp, 1.0), 0.0)
        else:
            self.Kaw = check_gain("Kaw", Kaw, n)
        self.gravity = check_gravity(gravity, n)

    @property
    def n(self) -> int:
        return self.Kp.shape[0]

    @property
    def state_size(self) -> int:
        return self.n

    def __call__(self, t, q_meas, qd_meas, ref: ReferenceSample, z):
        e = ref.q - q_meas
        v = self.Kp * e + self.Ki * z + self.Kv * (ref.qd - qd_meas)
        v = v + gravity_voltage(self.gravity, q_meas, ref.q)
        u = saturate(v, self.u_max)
        return u, e + self.Kaw * (u - v)
