"""The controller interface: delayed measurements and a reference sample in, voltages out.

A controller sees the measured state delayed by the latency tau, ``q(t - tau)`` and
``q'(t - tau)`` (eq. 9), the reference ``(q_r, q_r', q_r'')`` at the current time and, if it has
one, its own internal state ``z`` (e.g. a PID integrator), which is not delayed. It returns the
motor voltages ``u`` and ``z'``. Gains are pytree leaves, so ``jax.grad`` and ``jax.vmap`` reach
them.
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.validate import check_finite, check_positive, check_vector


class ReferenceSample(NamedTuple):
    """Desired joint positions, velocities and accelerations at one time, each ``(n,)``."""

    q: Array
    qd: Array
    qdd: Array


class AbstractController(eqx.Module):
    """Base class of the delayed feedback laws; subclass it to write your own controller.

    The closed loop (:class:`jaxdelay.ClosedLoop`) calls, at every time t,

    ``u, z_dot = controller(t, q_meas, qd_meas, ref, z)``

    with ``t`` the time [s] (scalar), ``q_meas = q(t - tau)`` and ``qd_meas = q'(t - tau)``
    the delayed measurement ``(n,)`` (eq. 9), ``ref`` a :class:`ReferenceSample`
    ``(q, qd, qdd)`` of the reference at t (not delayed), and ``z`` the controller's own state
    ``(state_size,)`` (not delayed; an empty array when it has none). It returns the motor
    voltages ``u`` ``(n,)`` [V] and ``z_dot`` = z' ``(state_size,)`` (``z[:0]`` when stateless).

    To implement:

    * fields: the gains and models, as equinox fields (array fields are pytree leaves, so
      ``jax.grad``/``jax.vmap`` reach them; mark configuration ``eqx.field(static=True)``);
    * :attr:`n` (property): the number of joints;
    * ``__call__(self, t, q_meas, qd_meas, ref, z) -> (u, z_dot)``: pure jnp code (it is
      traced by ``jax.jit`` and differentiated);
    * optionally :attr:`state_size` (default 0) for an internal state z (e.g. an integrator).

    Example: the README's "write your own controller" section (a PD with gravity compensation);
    the library's own: :class:`~jaxdelay.control.DelayedPD` (eq. 18),
    :class:`~jaxdelay.control.DelayedPID`, :class:`~jaxdelay.control.DelayedComputedTorque`
    (eqs. 17, 20), and :class:`~jaxdelay.control.GravityCompensation` to add g(q) to a law.
    """

    @property
    @abc.abstractmethod
    def n(self) -> int:
        """Number of joints."""

    @property
    def state_size(self) -> int:
        """Length of the controller's internal state z (0 when it has none)."""
        return 0

    @abc.abstractmethod
    def __call__(
        self, t: Array, q_meas: Array, qd_meas: Array, ref: ReferenceSample, z: Array
    ) -> tuple[Array, Array]:
        """``(u, z_dot)``: voltages ``(n,)`` [V] and z' ``(state_size,)`` at time ``t`` [s] from
        the delayed measurement ``q_meas = q(t - tau)``, ``qd_meas = q'(t - tau)`` ``(n,)``, the
        reference sample ``ref`` at t and the controller state ``z`` ``(state_size,)``."""


def check_gain(name: str, value, n: int, strict: bool = False) -> Array:
    """A per-joint gain: a scalar (broadcast) or ``(n,)``, finite and >= 0 (> 0 if strict)."""
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    if arr.ndim == 0:
        arr = jnp.full((n,), arr)
    if arr.ndim > 1:  # e.g. a gain matrix: these controllers take one gain per joint
        raise ValueError(
            f"{name} must be a scalar or one gain per joint, shape ({n},); got shape "
            f"{tuple(arr.shape)}"
        )
    arr = check_vector(name, arr, n)
    check_finite(name, arr)
    check_positive(name, arr, strict=strict)
    return arr


def check_limit(name: str, value, n: int) -> Array | None:
    """An optional per-joint voltage limit [V] (> 0), or None for no saturation."""
    return None if value is None else check_gain(name, value, n, strict=True)


def saturate(u: Array, u_max: Array | None) -> Array:
    """Clip each voltage to [-u_max, u_max]; identity when ``u_max`` is None."""
    return u if u_max is None else jnp.clip(u, -u_max, u_max)


def gain_count(*gains) -> int:
    """Number of joints implied by per-joint gains (scalars broadcast; 1 if all are scalars).

    The length of the first axis, not the size: a (2, 2) gain on 2 joints is then reported as
    "shape (2,); got shape (2, 2)" by :func:`check_gain`, not as "shape (4,)"."""
    return max(int(np.shape(g)[0]) if np.ndim(g) else 1 for g in gains)
