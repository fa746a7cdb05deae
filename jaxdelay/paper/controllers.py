"""The controllers of the paper's simulation study (Section 5), one definition each.

The paper does not print its PID baseline's gains; the library's choice, shared by the report's
simulation section, the closed-loop benchmarks and the tests, is defined here once.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxdelay.control import DelayedComputedTorque, DelayedPID
from jaxdelay.model.plant import Plant

__all__ = ["paper_computed_torque", "paper_pid"]


def paper_pid(plant: Plant, bandwidth: float = 5.0) -> DelayedPID:
    """PID on voltages with bandwidth ``lambda`` [rad/s] without delay.

    Kp = lambda N_v C_E (the decoupled joint's slow pole -Kp / (N_v C_E) at -lambda),
    Ki = lambda Kp / 4, Kv = 0.
    """
    kp = bandwidth * plant.motors.back_emf_gain()
    return DelayedPID(kp, bandwidth * kp / 4.0, jnp.zeros_like(kp))


def paper_computed_torque(plant: Plant, bandwidth: float = 5.0) -> DelayedComputedTorque:
    """The delayed computed torque (eqs. 17 + 20, exact model): Kp = w^2, Kv = 2 w, w = lambda."""
    return DelayedComputedTorque.critically_damped(plant, bandwidth)
