"""Learning the voltage PD gains of eq. (18) by gradient descent through the delayed loop.

The design variable is the pytree ``{"Kp": (n,), "Kv": (n,)}`` of positive gains; the loss is the
tracking objective of :mod:`jaxdelay.objectives` (per-joint normalised ISE, averaged over joints)
plus an optional control-effort term, evaluated by :func:`jaxdelay.simulate` with the loop's
Jacobian frozen (``"ros2-frozen"``) so that each gradient costs a few forward runs.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxdelay.closed_loop import simulate
from jaxdelay.control.pd import DelayedPD
from jaxdelay.model.plant import Plant, join_state
from jaxdelay.objectives import control_effort, tracking_error
from jaxdelay.optimize import OptimizeResult, minimize
from jaxdelay.reference.base import AbstractReference


def pd_tracking_loss(
    plant: Plant,
    reference: AbstractReference,
    tau: float,
    t1: float,
    dt: float,
    scale,
    *,
    x0=None,
    effort_weight: float = 0.0,
    u_scale: float = 1.0,
    max_delay: float | None = None,
):
    """A function ``gains -> loss`` for the delayed PD of eq. (18).

    ``loss = mean_i ISE_i + effort_weight * mean_i effort_i`` with ISE the normalised integrated
    squared tracking error (:func:`jaxdelay.objectives.tracking_error`, ``scale`` the joint
    amplitudes) and effort the mean squared voltage over ``u_scale`` [V].
    """
    if x0 is None:
        x0 = join_state(reference(0.0).q, jnp.zeros(plant.n))
    max_delay = tau if max_delay is None else max_delay

    def loss(gains):
        sim = simulate(
            plant,
            DelayedPD(gains["Kp"], gains["Kv"]),
            reference,
            tau,
            t1,
            dt,
            x0=x0,
            method="ros2-frozen",
            max_delay=max_delay,
        )
        value = jnp.mean(tracking_error(sim, scale))
        if effort_weight:
            value = value + effort_weight * jnp.mean(control_effort(sim, u_scale))
        return value

    return loss


def learn_pd_gains(loss, initial: dict, **minimize_kwargs) -> OptimizeResult:
    """Minimise ``loss`` (e.g. from :func:`pd_tracking_loss`) from ``initial`` gains."""
    missing = {"Kp", "Kv"} - set(initial)
    if missing:
        raise ValueError(f"initial gains must have keys 'Kp' and 'Kv'; missing {sorted(missing)}")
    return minimize(
        loss,
        {"Kp": jnp.asarray(initial["Kp"], float), "Kv": jnp.asarray(initial["Kv"], float)},
        **minimize_kwargs,
    )
