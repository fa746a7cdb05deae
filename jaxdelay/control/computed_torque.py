"""The paper's delayed computed-torque law, eq. (17), mapped to motor voltages by eq. (20)."""

from __future__ import annotations

import equinox as eqx
from jax import Array

from jaxdelay.control.base import (
    AbstractController,
    ReferenceSample,
    check_gain,
    check_limit,
    gain_count,
    saturate,
)
from jaxdelay.control.gravity import GravitySource, check_source, gravity_torques
from jaxdelay.model.plant import Plant


class DelayedComputedTorque(AbstractController):
    """Computed torque from delayed measurements, turned into voltages through the motor model.

    With q_d = q(t - tau), q_d' = q'(t - tau) and the tracking errors e = q_r - q_d,
    e' = q_r' - q_d' (the paper's eq. 14 writes the errors as q(t) - q(t - tau), which needs the
    unmeasurable q(t); the tracking form is what a controller can compute):

        a   = q_r'' + Kv e' + Kp e                                   (commanded acceleration)
        tau = H^(q_d) a + V^(q_d, q_d') q_d' + G^(q_g)                (eq. 17)
        U_i = (t_i a_i - a22_i t_i q_d,i' - d2_i tau_i) / b2_i        (eq. 20, per actuator)

    H^, V^, G^ and the motor parameters come from ``model``, the controller's own estimate of
    the plant, so model mismatch is studied by giving it a different :class:`Plant`. With an
    exact model and no delay the joint errors obey e'' + Kv e' + Kp e = 0 exactly.

    The gravity term is the law's gravity compensation: G^ at ``q_g = q_d`` (eq. 17; the delayed
    measurement, default) or at ``q_g = q_r(t)`` (feed-forward), chosen by ``gravity_source``.
    At rest on the reference both give ``U = -d2 G^(q_r) / b2``, the holding voltage of
    :func:`jaxdelay.control.gravity.holding_voltage`.

    Args:
        model: the controller's model of the plant.
        Kp: ``(n,)`` or scalar [1/s^2], >= 0.  Kv: ``(n,)`` or scalar [1/s], >= 0.
        u_max: optional voltage limit per joint [V].
        coriolis: include V^ q_d' (default True).  gravity: include G^ (default True).
        gravity_source: a :class:`~jaxdelay.control.GravitySource` (or its value): where G^ is
            evaluated; default the delayed measurement (eq. 17).
    """

    model: Plant
    Kp: Array
    Kv: Array
    u_max: Array | None
    coriolis: bool = eqx.field(static=True)
    gravity: bool = eqx.field(static=True)
    gravity_source: GravitySource = eqx.field(static=True)

    def __init__(
        self,
        model: Plant,
        Kp,
        Kv,
        u_max=None,
        coriolis=True,
        gravity=True,
        gravity_source=GravitySource.DELAYED_MEASUREMENT,
    ):
        if not isinstance(model, Plant):
            raise ValueError(f"model must be a Plant; got {type(model).__name__}")
        n = model.n
        if gain_count(Kp, Kv) not in (1, n):
            raise ValueError(f"Kp and Kv must be scalars or have shape ({n},) for {n} joints")
        self.model = model
        self.Kp = check_gain("Kp", Kp, n)
        self.Kv = check_gain("Kv", Kv, n)
        self.u_max = check_limit("u_max", u_max, n)
        self.coriolis = bool(coriolis)
        self.gravity = bool(gravity)
        self.gravity_source = check_source("gravity_source", gravity_source)

    @classmethod
    def critically_damped(cls, model: Plant, omega, **kwargs) -> DelayedComputedTorque:
        """Gains Kp = omega^2, Kv = 2 omega: error dynamics with a double pole at -omega."""
        omega = check_gain("omega", omega, model.n, strict=True)
        return cls(model, omega**2, 2.0 * omega, **kwargs)

    @property
    def n(self) -> int:
        return self.model.n

    def __call__(self, t, q_meas, qd_meas, ref: ReferenceSample, z):
        chain, motors, tr = self.model.chain, self.model.motors, self.model.transfer
        a = ref.qdd + self.Kv * (ref.qd - qd_meas) + self.Kp * (ref.q - q_meas)
        bias = 0.0
        if self.coriolis:  # V^ q_d' = h^(q_d, q_d') - G^(q_d)
            bias = chain.bias_forces(q_meas, qd_meas) - gravity_torques(chain, q_meas)
        if self.gravity:
            q_g = ref.q if self.gravity_source is GravitySource.REFERENCE else q_meas
            bias = bias + gravity_torques(chain, q_g)
        torque = chain.inertia_matrix(q_meas) @ a + bias
        u = (tr * a - motors.a22() * tr * qd_meas - motors.d2() * torque) / motors.b2()
        return saturate(u, self.u_max), z[:0]
