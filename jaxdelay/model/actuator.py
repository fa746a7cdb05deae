"""DC-motor actuators of the paper, eqs. (5)-(7).

Each joint i is driven by a DC motor with armature resistance ``R_R``, rotor inertia ``J_M``,
velocity reduction ``N_v``, torque reduction ``N_m``, torque constant ``C_M``, counter-EMF
constant ``C_E`` and viscous friction ``F``. The mechanical equation is the paper's eq. (5),

    N_v N_m J_M theta'' + F theta' + M = C_M N_m I_R,

and the electrical loop, which the paper shows only as a schema (Fig. 2), is taken with L_R ~ 0 as

    U = R_R I_R + C_E N_v theta'            (back-EMF of the motor shaft, speed N_v theta').

Eliminating I_R gives the second-order state-space model of eq. (6)-(7) for x_i = (theta, theta'):

    x_i' = A_i x_i + b_i U_i + d_i M_i,
    A_i = [[0, 1], [0, a22]],  a22 = -(F / (N_v N_m) + C_M C_E / R_R) / J_M,
    b_i = [0, C_M / (N_v J_M R_R)],   d_i = [0, -1 / (N_v J_M N_m)].

This is exactly eq. (7) as printed except for entry A_i[1, 0], printed as 1: eq. (5) has no
theta term, so the derivation gives 0 (a printed 1 would be a spring of unit stiffness per unit
inertia). The back-EMF term ``C_E N_v theta'`` is the choice that makes the printed a22 follow
from eq. (5); it is also the back-EMF gain ``N_v C_E`` that appears in the gain formula eq. (19).
"""

from __future__ import annotations

import numbers

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.validate import (
    check_array,
    check_finite,
    check_positive,
    check_vector,
    is_concrete,
)

_FIELDS = ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m", "F")


class DCMotors(eqx.Module):
    """Parameters of n DC-motor actuators, one entry per joint (SI units).

    Each parameter is a ``(n,)`` array or a scalar shared by every joint; ``n`` is the length of
    the array arguments, or the keyword ``n`` where all are scalars (``DCMotors(8.4, 6.5e-6,
    473.0, 2.02e4, 2.12e-3, 115.0, n=6)``).

    Attributes (each shape ``(n,)``):
        R_R: armature (rotor circuit) resistance [ohm], > 0.
        J_M: rotor inertia [kg m^2], > 0.
        N_v: velocity reduction coefficient [-], > 0.
        C_M: torque constant C_n of eq. (5) [N m / A], > 0.
        C_E: counter-EMF coefficient [V s / rad], >= 0. C_E = 0 (no back-EMF) is a valid model
            here (a22 = -F / (N_v N_m J_M), no division by C_E), but a configuration's
            ``robot.motors.C_E`` must be > 0: the commands measure gains in units of N_v C_E.
        N_m: torque reduction coefficient [-], > 0.
        F: viscous friction coefficient [N m s / rad], >= 0 (Table 2 gives none; default 0).
    """

    R_R: Array
    J_M: Array
    N_v: Array
    C_M: Array
    C_E: Array
    N_m: Array
    F: Array

    def __init__(self, R_R, J_M, N_v, C_M, C_E, N_m, F=0.0, *, n: int | None = None):
        values = dict(R_R=R_R, J_M=J_M, N_v=N_v, C_M=C_M, C_E=C_E, N_m=N_m)
        values["F"] = 0.0 if F is None else F
        if n is not None and (isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1):
            raise ValueError(f"DCMotors: n must be a number of joints >= 1; got {n!r}")
        lengths = [np.shape(v)[0] for v in values.values() if np.ndim(v) == 1]
        if n is None:
            if not lengths:
                raise ValueError(
                    "DCMotors: every parameter is a scalar, so the number of joints is unknown; "
                    "pass n= (or one parameter per joint)"
                )
            n = lengths[0]  # a vector of another length is reported below, by name
        for name, v in values.items():
            if np.ndim(v) == 0:
                v = jnp.full(n, check_array(f"DCMotors.{name}", v, ()))
            v = check_vector(f"DCMotors.{name}", v, n)
            if is_concrete(v):
                check_finite(f"DCMotors.{name}", v)
                check_positive(f"DCMotors.{name}", v, strict=name not in ("C_E", "F"))
            setattr(self, name, v)

    @property
    def n(self) -> int:
        """Number of actuators."""
        return self.R_R.shape[0]

    def _params(self) -> dict:
        return {f: getattr(self, f) for f in _FIELDS}

    def a22(self) -> Array:
        """Velocity coefficient a22 of eq. (7) [1/s] (:func:`eq7_a22`)."""
        return eq7_a22(**self._params())

    def b2(self) -> Array:
        """Voltage gain b2 of eq. (7) [rad / (V s^2)] (:func:`eq7_b2`)."""
        return eq7_b2(**self._params())

    def d2(self) -> Array:
        """Load-torque gain d2 of eq. (7) [rad / (N m s^2)] (:func:`eq7_d2`)."""
        return eq7_d2(**self._params())

    def reflected_inertia(self) -> Array:
        """Motor inertia seen at the joint, N_v N_m J_M = -1/d2 (added to H_ii in eq. 19)."""
        return self.N_v * self.N_m * self.J_M

    def back_emf_gain(self) -> Array:
        """Back-EMF voltage per unit joint speed, N_v C_E [V s / rad]."""
        return self.N_v * self.C_E

    def torque_gain(self) -> Array:
        """Joint torque per ampere, N_m C_M [N m / A]."""
        return self.N_m * self.C_M

    def replace(self, **changes) -> DCMotors:
        """A copy with some parameters changed (validated like the constructor; a scalar is
        broadcast to every joint)."""
        unknown = set(changes) - set(_FIELDS)
        if unknown:
            raise ValueError(
                f"DCMotors.replace: unknown parameter(s) {sorted(unknown)}; "
                f"allowed: {list(_FIELDS)}"
            )
        values = {f: getattr(self, f) for f in _FIELDS}
        values.update(changes)
        return DCMotors(**values, n=self.n)


# Eq. (7) as functions of the parameters (arrays or plain floats, one joint or all), so that
# DCMotors and the paper's typo search (jaxdelay.paper.actuator_section) share one formula;
# each takes all the parameters by name (``**DCMotors fields``) and ignores those it lacks.
def eq7_a22(*, R_R, J_M, N_v, C_M, C_E, N_m, F=0.0, **_):
    """a22 = -(F / (N_v N_m) + C_M C_E / R_R) / J_M of eq. (7) [1/s]."""
    return -(F / (N_v * N_m) + C_M * C_E / R_R) / J_M


def eq7_b2(*, R_R, J_M, N_v, C_M, **_):
    """b2 = C_M / (N_v J_M R_R) of eq. (7) [rad / (V s^2)]."""
    return C_M / (N_v * J_M * R_R)


def eq7_d2(*, J_M, N_v, N_m, **_):
    """d2 = -1 / (N_v J_M N_m) of eq. (7) [rad / (N m s^2)]; negative (a load decelerates)."""
    return -1.0 / (N_v * J_M * N_m)


def actuator_matrices(motors: DCMotors):
    """State-space matrices of eq. (6)-(7) for every actuator, with L_R ~ 0.

    Args:
        motors: the actuator parameters (n joints).

    Returns:
        ``(A, b, d)`` with shapes ``(n, 2, 2)``, ``(n, 2)``, ``(n, 2)`` such that
        ``x_i' = A[i] x_i + b[i] U_i + d[i] M_i`` for ``x_i = (theta_i, theta_i')``.
        ``A[i, 1, 0]`` is 0 (the derivation from eq. 5), not the 1 printed in eq. (7).
    """
    n = motors.n
    zeros, ones = jnp.zeros(n), jnp.ones(n)
    A = jnp.stack([jnp.stack([zeros, ones], -1), jnp.stack([zeros, motors.a22()], -1)], axis=-2)
    b = jnp.stack([zeros, motors.b2()], -1)
    d = jnp.stack([zeros, motors.d2()], -1)
    return A, b, d
