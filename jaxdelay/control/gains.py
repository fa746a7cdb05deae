"""PD gains of the paper's eq. (19), as printed and as derived by critical damping.

Each joint, decoupled (off-diagonal H ignored), driven through its motor with L_R ~ 0 by the
voltage PD law U = Kp (q_ref - q) - Kv q', obeys

    (J_eff R_R / (N_m C_M)) q'' + (F R_R / (N_m C_M) + N_v C_E + Kv) q' + Kp q = Kp q_ref,

with J_eff = H_ii + N_v N_m J_M (joint inertia plus reflected motor inertia). Placing the natural
frequency at half the structural frequency, omega_n = omega_0 / 2, and damping it critically gives

    Kp = (omega_0 / 2)^2 J_eff R_R / (N_m C_M),
    Kv = 2 sqrt(Kp J_eff R_R / (N_m C_M)) - F R_R / (N_m C_M) - N_v C_E.

Kp is eq. (19) as printed (which states it as an upper bound). The printed Kv,
``2 (Kp J_eff R_R - F R_R)^(1/2) / (N_m C_M) - N_v C_E``, takes the square root of a sum of terms
with different units and divides it by N_m C_M outside the root; it is kept as
:func:`eq19_gains_printed` for comparison only.

For the paper's motors the back-EMF damping N_v C_E alone exceeds critical damping unless
omega_0 > N_v C_E N_m C_M / (J_eff R_R) (about 2e5 rad/s), so the critical-damping Kv is negative
(it would cancel the motor's own damping by positive velocity feedback). :func:`eq19_gains`, the
library default, therefore clips Kv at zero by default: the loop is then over-damped with no
derivative action, which is the closest non-negative design to the derivation.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxdelay.model.actuator import DCMotors
from jaxdelay.validate import check_finite, check_positive, check_vector


def effective_inertia(H_diag: Array, motors: DCMotors) -> Array:
    """J_eff = H_ii + N_v N_m J_M ``(n,)`` [kg or kg m^2], the inertia in eq. (19)."""
    return H_diag + motors.reflected_inertia()


def _voltage_to_force(motors: DCMotors) -> Array:
    """R_R / (N_m C_M) [V / N]: the voltage per unit joint force at stall."""
    return motors.R_R / (motors.N_m * motors.C_M)


def _check(H_diag, motors, omega0):
    n = motors.n
    H_diag = check_vector("H_diag", H_diag, n)
    check_finite("H_diag", H_diag)
    check_positive("H_diag", H_diag, strict=False)
    omega0 = jnp.broadcast_to(jnp.asarray(omega0, dtype=H_diag.dtype), (n,))
    check_finite("omega0", omega0)
    check_positive("omega0", omega0)
    return H_diag, omega0


def kp_eq19(H_diag: Array, motors: DCMotors, omega0) -> Array:
    """Kp of eq. (19) [V per m or V per rad]: (omega0/2)^2 J_eff R_R / (N_m C_M).

    Args:
        H_diag: ``(n,)`` diagonal of H(q) at the design configuration.
        motors: actuator parameters.
        omega0: scalar or ``(n,)`` structural natural frequency [rad/s], > 0.
    """
    H_diag, omega0 = _check(H_diag, motors, omega0)
    return (0.5 * omega0) ** 2 * effective_inertia(H_diag, motors) * _voltage_to_force(motors)


def kv_critical(Kp: Array, H_diag: Array, motors: DCMotors) -> Array:
    """Kv [V s per m or per rad] that damps the decoupled joint critically (may be negative)."""
    g = _voltage_to_force(motors)
    return (
        2.0 * jnp.sqrt(Kp * effective_inertia(H_diag, motors) * g)
        - motors.F * g
        - motors.back_emf_gain()
    )


def eq19_gains(H_diag: Array, motors: DCMotors, omega0, clip_kv: bool = True):
    """Library default: Kp of eq. (19) and the critical-damping Kv, clipped at 0 when ``clip_kv``.

    Returns:
        ``(Kp, Kv)``, each ``(n,)``.
    """
    Kp = kp_eq19(H_diag, motors, omega0)
    Kv = kv_critical(Kp, jnp.asarray(H_diag, dtype=Kp.dtype), motors)
    return Kp, (jnp.maximum(Kv, 0.0) if clip_kv else Kv)


def eq19_gains_printed(H_diag: Array, motors: DCMotors, omega0):
    """Eq. (19) exactly as printed (Kv dimensionally inconsistent; for comparison only)."""
    Kp = kp_eq19(H_diag, motors, omega0)
    J = effective_inertia(jnp.asarray(H_diag, dtype=Kp.dtype), motors)
    root = jnp.sqrt(Kp * J * motors.R_R - motors.F * motors.R_R)
    Kv = 2.0 * root / (motors.N_m * motors.C_M) - motors.N_v * motors.C_E
    return Kp, Kv


def omega0_from_kp(Kp: Array, H_diag: Array, motors: DCMotors) -> Array:
    """The omega0 [rad/s] for which eq. (19) gives ``Kp`` (its inverse)."""
    return 2.0 * jnp.sqrt(Kp / (effective_inertia(H_diag, motors) * _voltage_to_force(motors)))


def decoupled_joint_poles(Kp: Array, Kv: Array, H_diag: Array, motors: DCMotors) -> Array:
    """Closed-loop poles ``(n, 2)`` [1/s] of each decoupled joint, U = -Kp q - Kv q', no delay.

    Roots of J_eff R_R/(N_m C_M) s^2 + (F R_R/(N_m C_M) + N_v C_E + Kv) s + Kp, the slow root first.
    """
    g = _voltage_to_force(motors)
    a = effective_inertia(H_diag, motors) * g
    b = motors.F * g + motors.back_emf_gain() + Kv
    c = Kp
    disc = jnp.sqrt((b * b - 4 * a * c).astype(complex))
    # numerically stable pair: q = -(b + sign(b) sqrt(disc)) / 2
    sign = jnp.where(b >= 0, 1.0, -1.0)
    qq = -0.5 * (b + sign * disc)
    r1, r2 = c / qq, qq / a
    slow_first = jnp.abs(r1) <= jnp.abs(r2)
    return jnp.stack([jnp.where(slow_first, r1, r2), jnp.where(slow_first, r2, r1)], axis=-1)
