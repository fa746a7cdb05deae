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


class DelayedPD(AbstractController):
    """u = Kp (q_r - q(t - tau)) + Kv (q_r' - q'(t - tau)), optionally saturated.

    Eq. (18) regulates to zero with K = diag(Kp, Kv) on the output C x; with a reference this is
    its tracking form. Gains from eq. (19): :func:`jaxdelay.control.eq19_gains`.

    Args:
        Kp: ``(n,)`` or scalar [V per m or V per rad], >= 0.
        Kv: ``(n,)`` or scalar [V s per m or V s per rad], >= 0.
        u_max: optional voltage limit per joint [V], > 0.
    """

    Kp: Array
    Kv: Array
    u_max: Array | None

    def __init__(self, Kp, Kv, u_max=None):
        n = gain_count(Kp, Kv)
        self.Kp = check_gain("Kp", Kp, n)
        self.Kv = check_gain("Kv", Kv, n)
        self.u_max = check_limit("u_max", u_max, n)

    @property
    def n(self) -> int:
        return self.Kp.shape[0]

    def __call__(self, t, q_meas, qd_meas, ref: ReferenceSample, z):
        u = self.Kp * (ref.q - q_meas) + self.Kv * (ref.qd - qd_meas)
        return saturate(u, self.u_max), z[:0]
