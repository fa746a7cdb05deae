r"""Gravity compensation in motor voltages, from the controller's own model of the plant.

The coupled robot-actuator equation (eqs. 10-11, :class:`jaxdelay.Plant`) is

.. math:: (T - D H(q))\, q'' = a\, T q' + b\, U + D\, h(q, q'),

with ``T = diag(t_i)``, ``a = diag(a22_i)``, ``b = diag(b2_i)``, ``D = diag(d2_i)`` of eq. (7)
and ``h(q, 0) = g(q)`` the gravity torques of eq. (8). At rest (``q' = q'' = 0``) the voltage
that holds the arm at ``q`` against gravity is therefore

.. math:: U_g(q) = -b^{-1} D\, g(q), \qquad U_{g,i} = -d_{2,i}\, g_i(q) / b_{2,i}

(``d2 < 0``, so ``U_g`` pushes against the weight); the transfer coefficients ``t_i`` multiply
only ``q'`` and ``q''`` and drop out. A controller adds ``U_g`` evaluated at one of

* :attr:`GravitySource.REFERENCE`: the reference ``q_r(t)`` (feed-forward; no delay in it);
* :attr:`GravitySource.DELAYED_MEASUREMENT`: the measured ``q(t - tau)`` (feedback; the
  delay enters through g).

``g``, ``d2`` and ``b2`` come from :attr:`GravityCompensation.model`, the controller's estimate
of the plant, which need not be the simulated plant: give it, e.g., masses 10 % off to study
model mismatch. With an exact model and a constant reference the delayed PD of eq. (18) then
settles exactly on the reference (without it, short by ``e`` with ``Kp e = U_g(q_r - e)``).
"""

from __future__ import annotations

import enum

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from jaxdelay.model.chain import OpenChain
from jaxdelay.model.plant import Plant

__all__ = ["GravityCompensation", "GravitySource", "gravity_torques", "holding_voltage"]


def gravity_torques(chain: OpenChain, q: Array) -> Array:
    """g(q) ``(n,)`` [N or N m]: the bias forces h(q, q') of eq. (8) at q' = 0."""
    # The one place the controllers take g from: switch to a dedicated gravity method of the
    # chain here once it has one.
    return chain.bias_forces(q, jnp.zeros_like(q))


def holding_voltage(plant: Plant, q: Array) -> Array:
    """U_g(q) = -d2 g(q) / b2 ``(n,)`` [V]: the voltages that hold ``plant`` static at ``q``."""
    return -plant.motors.d2() * gravity_torques(plant.chain, q) / plant.motors.b2()


class GravitySource(enum.Enum):
    """Where a controller evaluates its gravity term."""

    #: ``U_g(q_r(t))``: feed-forward from the reference.
    REFERENCE = "reference"
    #: ``U_g(q(t - tau))``: from the delayed measurement.
    DELAYED_MEASUREMENT = "delayed-measurement"


class GravityCompensation(eqx.Module):
    """The voltage ``U_g(q_s) = -d2^ g^(q_s) / b2^`` added to a controller's output.

    ``q_s`` is the reference ``q_r(t)`` or the delayed measurement ``q(t - tau)`` (``source``);
    ``g^``, ``d2^``, ``b2^`` are those of ``model``, the controller's estimate of the plant.
    Pass one to :class:`~jaxdelay.control.DelayedPD` or :class:`~jaxdelay.control.DelayedPID`
    as ``gravity=``; the voltage is added before saturation.

    Args:
        model: the controller's model of the plant (a :class:`jaxdelay.Plant`).
        source: a :class:`GravitySource` (or its value, ``"reference"`` /
            ``"delayed-measurement"``); default the reference.
    """

    model: Plant
    source: GravitySource = eqx.field(static=True)

    def __init__(self, model: Plant, source: GravitySource | str = GravitySource.REFERENCE):
        if not isinstance(model, Plant):
            raise ValueError(f"model must be a jaxdelay.Plant; got {type(model).__name__}")
        self.source = check_source("source", source)
        self.model = model

    @property
    def n(self) -> int:
        return self.model.n

    def __call__(self, q_meas: Array, q_ref: Array) -> Array:
        """U_g ``(n,)`` [V] at the reference or the delayed measurement (per ``source``)."""
        q = q_ref if self.source is GravitySource.REFERENCE else q_meas
        return holding_voltage(self.model, q)


def check_source(name: str, value) -> GravitySource:
    """A :class:`GravitySource` from itself or its value; the error names ``name``."""
    try:
        return GravitySource(value)
    except ValueError:
        allowed = [s.value for s in GravitySource]
        raise ValueError(
            f"{name} must be a GravitySource or one of {allowed}; got {value!r}"
        ) from None


def check_gravity(gravity, n: int) -> GravityCompensation | None:
    """An optional :class:`GravityCompensation` for ``n`` joints."""
    if gravity is None:
        return None
    if not isinstance(gravity, GravityCompensation):
        raise ValueError(
            f"gravity must be a GravityCompensation or None; got {type(gravity).__name__}"
        )
    if gravity.n != n:
        raise ValueError(f"gravity's model has {gravity.n} joints but the gains are for {n}")
    return gravity


def gravity_voltage(gravity: GravityCompensation | None, q_meas: Array, q_ref: Array):
    """U_g, or 0.0 when there is no compensation."""
    return 0.0 if gravity is None else gravity(q_meas, q_ref)
