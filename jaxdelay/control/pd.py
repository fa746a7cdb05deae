"""Decentralised delayed PD on the motor voltages: the paper's eq. (18), u = -K C x, as tracking."""

from __future__ import annotations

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


class DelayedPD(AbstractController):
    """u = sat(Kp (q_r - q(t - tau)) + Kv (q_r' - q'(t - tau)) + U_g), U_g optional.

    Eq. (18) regulates to zero with K = diag(Kp, Kv) on the output C x; with a reference this is
    its tracking form. Gains from eq. (19): :func:`jaxdelay.control.eq19_gains`.

    Under gravity the plain law settles short of a constant reference by e with
    ``Kp e = U_g(q_r - e)``, ``U_g(q) = -d2 g(q) / b2`` the holding voltage. ``gravity`` adds
    ``U_g(q_r(t))`` (feed-forward) or ``U_g(q(t - tau))`` (delayed measurement) computed from
    the controller's own plant model; see :mod:`jaxdelay.control.gravity`.

    Args:
        Kp: ``(n,)`` or scalar [V per m or V per rad], >= 0.
        Kv: ``(n,)`` or scalar [V s per m or V s per rad], >= 0.
        u_max: optional voltage limit per joint [V], > 0.
        gravity: optional :class:`~jaxdelay.control.GravityCompensation` (default none).
    """

    Kp: Array
    Kv: Array
    u_max: Array | None
    gravity: GravityCompensation | None

    def __init__(self, Kp, Kv, u_max=None, *, gravity: GravityCompensation | None = None):
        n = gain_count(Kp, Kv)
        if n == 1 and isinstance(gravity, GravityCompensation):
            n = gravity.n  # scalar gains broadcast to the model's joints
        self.Kp = check_gain("Kp", Kp, n)
        self.Kv = check_gain("Kv", Kv, n)
        self.u_max = check_limit("u_max", u_max, n)
        self.gravity = check_gravity(gravity, n)

    @property
    def n(self) -> int:
        return self.Kp.shape[0]

    def __call__(self, t, q_meas, qd_meas, ref: ReferenceSample, z):
        u = self.Kp * (ref.q - q_meas) + self.Kv * (ref.qd - qd_meas)
        u = u + gravity_voltage(self.gravity, q_meas, ref.q)
        return saturate(u, self.u_max), z[:0]
