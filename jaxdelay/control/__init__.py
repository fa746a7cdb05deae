"""Controllers and gain design (eq. 19)."""

from jaxdelay.control.gains import (
    decoupled_joint_poles,
    effective_inertia,
    eq19_gains,
    eq19_gains_printed,
    kp_eq19,
    kv_critical,
    omega0_from_kp,
)

__all__ = [
    "decoupled_joint_poles",
    "effective_inertia",
    "eq19_gains",
    "eq19_gains_printed",
    "kp_eq19",
    "kv_critical",
    "omega0_from_kp",
]
