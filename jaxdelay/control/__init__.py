"""Controllers and gain design (eq. 19)."""

from jaxdelay.control.base import AbstractController, ReferenceSample
from jaxdelay.control.computed_torque import DelayedComputedTorque
from jaxdelay.control.gains import (
    decoupled_joint_poles,
    effective_inertia,
    eq19_gains,
    eq19_gains_printed,
    kp_eq19,
    kv_critical,
    omega0_from_kp,
)
from jaxdelay.control.gravity import (
    GravityCompensation,
    GravitySource,
    gravity_torques,
    holding_voltage,
)
from jaxdelay.control.pd import DelayedPD
from jaxdelay.control.pid import DelayedPID

__all__ = [
    "AbstractController",
    "DelayedComputedTorque",
    "DelayedPD",
    "DelayedPID",
    "GravityCompensation",
    "GravitySource",
    "ReferenceSample",
    "decoupled_joint_poles",
    "effective_inertia",
    "eq19_gains",
    "eq19_gains_printed",
    "gravity_torques",
    "holding_voltage",
    "kp_eq19",
    "kv_critical",
    "omega0_from_kp",
]
