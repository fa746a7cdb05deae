"""The delayed closed loop: plant + controller + reference -> a DDE, and :func:`simulate`.

The loop state is ``y = (x, z)``: the plant state x = (q_1, q_1', ..., q_n, q_n') of eq. (10)
and the controller's internal state z. The controller sees ``x(t - tau)`` (eq. 9), so

    y'(t) = F(t, y(t), y(t - tau)) = (f(x(t), u), z'),
    (u, z') = controller(q(t - tau), q'(t - tau), r(t), z(t)),

a delay differential equation solved by :func:`jaxdelay.solve_dde`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.control.base import AbstractController
from jaxdelay.model.plant import Plant, join_state, split_state
from jaxdelay.reference.base import AbstractReference
from jaxdelay.solver import AbstractDelay, solve_dde
from jaxdelay.solver.memory import (
    MAX_FIXED_STEPS,
    adaptive_estimate,
    check_memory,
    fixed_step_estimate,
    fixed_step_grid,
    ring_size,
)
from jaxdelay.solver.solution import raise_if_failed, throw_if_failed, time_reached
from jaxdelay.solver.solve_dde import check_throw
from jaxdelay.validate import is_concrete

#: a loop state component beyond this (SI units: rad, m, rad/s, m/s, A) counts as diverged. The
#: paper's robot moves O(0.01-1) rad or m at O(1-100) rad/s with currents of O(1-10) A, so 1e8 is
#: six orders of magnitude past any state a stable loop reaches, and far below float64 overflow.
DIVERGENCE_BOUND = 1e8


def rest_state(reference: AbstractReference, t=0.0) -> Array:
    """The plant state at rest on the reference at time ``t``: x = (q_r(t), 0), ``(2n,)``."""
    q_r = reference(t).q
    return join_state(q_r, jnp.zeros_like(q_r))


class ClosedLoop(eqx.Module):
    """The vector field F(t, y, y_delayed, args) of the delayed loop (``args`` is unused)."""

    plant: Plant
    controller: AbstractController
    reference: AbstractReference

    def __init__(self, plant: Plant, controller: AbstractController, reference: AbstractReference):
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a Plant; got {type(plant).__name__}")
        if not isinstance(controller, AbstractController):
            raise ValueError(f"controller must be a controller; got {type(controller).__name__}")
        if not isinstance(reference, AbstractReference):
            raise ValueError(f"reference must be a reference; got {type(reference).__name__}")
        if controller.n != plant.n:
            raise ValueError(f"controller is for {controller.n} joints but plant has {plant.n}")
        shape = jax.eval_shape(lambda: reference(0.0).q).shape
        if shape != (plant.n,):
            raise ValueError(f"reference gives q of shape {shape}; the plant needs ({plant.n},)")
        self.plant, self.controller, self.reference = plant, controller, reference

    @property
    def size(self) -> int:
        """Length of the loop state y = (x, z)."""
        return 2 * self.plant.n + self.controller.state_size

    def inputs(self, t, y, y_delayed):
        """Voltages ``u`` ``(n,)`` and ``z'`` at time t."""
        n2 = 2 * self.plant.n
        q_d, qd_d = split_state(y_delayed[:n2])
        return self.controller(t, q_d, qd_d, self.reference(t), y[n2:])

    def __call__(self, t, y, y_delayed, args=None):
        u, zdot = self.inputs(t, y, y_delayed)
        return jnp.concatenate([self.plant(y[: 2 * self.plant.n], u), zdot])


class Simulation(eqx.Module):
    """A simulated delayed closed loop on the grid ``ts`` ``(N+1,)`` [s].

    Attributes:
        q, qd: ``(N+1, n)`` joint positions and velocities.  q_ref, qd_ref: the reference.
        error: ``q_ref - q`` ``(N+1, n)``.  u: ``(N+1, n)`` motor voltages [V].
        z: ``(N+1, m)`` controller states.  result, divergence_time: the solver's status.
        num_steps, num_rejected: accepted and rejected solver steps.
    """

    ts: Array
    q: Array
    qd: Array
    q_ref: Array
    qd_ref: Array
    u: Array
    z: Array
    result: Array
    divergence_time: Array
    tau: Array
    num_steps: Array
    num_rejected: Array

    @property
    def error(self) -> Array:
        return self.q_ref - self.q

    @property
    def x(self) -> Array:
        """Plant states ``(N+1, 2n)`` in the paper's layout."""
        return join_state(self.q, self.qd)

    def raise_if_failed(self) -> Simulation:
        """On the host: raise :class:`jaxdelay.SolverFailedError` if the solve failed."""
        raise_if_failed(self.result, self.divergence_time, what="simulation")
        return self


def simulate(
    plant: Plant,
    controller: AbstractController,
    reference: AbstractReference,
    tau,
    t1: float,
    dt: float | None = None,
    *,
    x0=None,
    method: str | None = None,
    rtol: float | None = None,
    atol=None,
    saveat=None,
    max_delay: float | None = None,
    max_steps: int = 4096,
    divergence_bound: float | None = DIVERGENCE_BOUND,
    throw: bool = True,
) -> Simulation:
    """Simulate the delayed closed loop from t = 0 to ``t1`` with a constant history.

    Args:
        plant, controller, reference: the loop's parts.
        tau: latency of the measured state [s], >= 0 (may be traced), or a time-varying delay
            ``tau(t)`` (:class:`jaxdelay.SampleAndHold`, :class:`jaxdelay.PiecewiseConstantDelay`,
            :class:`jaxdelay.SmoothDelay`; see :mod:`jaxdelay.solver.delays`); then
            ``Simulation.tau`` is the delay at each output time.
        t1: final time [s].
        dt: ``None`` (default): adaptive Rodas4 (L-stable, order 4, error-controlled by
            ``rtol`` / ``atol``, stepping onto the reference's jump times and their echoes
            ``t_j + k tau``), right for the paper's stiff actuators and for non-stiff arms alike.
            A number: fixed steps of that size [s] with ``method``.
        x0: ``(2n,)`` plant state held for t <= 0; default: at rest on the reference at t = 0.
        method: fixed steps only: a stepper instance or its name (see
            :data:`jaxdelay.solver.METHODS`): ``"ros2"`` (default; L-stable, order 2),
            ``"ros2-frozen"`` (``ROS2(frozen=True)``: the loop's Jacobian frozen at the initial
            state, cheaper steps), ``"rk4"`` (explicit; only for non-stiff plants).
        rtol, atol: adaptive steps: tolerances (defaults ``1e-6`` and ``1e-9`` in the state's
            units, m, rad, m/s, rad/s).
        saveat: adaptive steps: ``(K,)`` output times in ``[0, t1]``; default: the steps taken
            (padded to ``max_steps + 1`` by repeating the final point).
        max_delay: static bound on a traced tau for fixed steps (see :func:`jaxdelay.solve_dde`).
        max_steps: adaptive steps: bound on step attempts; it also sizes the stored history
            (see :func:`jaxdelay.solve_dde`): raise it for tight tolerances.
        divergence_bound: a state component beyond it flags the run as diverged
            (``RESULTS.BOUND_EXCEEDED``; default :data:`DIVERGENCE_BOUND`; ``None``: off).
        throw: ``True`` (default): a simulation that fails (``DIVERGED``, ``BOUND_EXCEEDED`` or
            ``MAX_STEPS_REACHED``) raises :class:`jaxdelay.SolverFailedError` naming the flags,
            the time reached or the divergence time, and what to change (``max_steps``,
            ``rtol``, the gains or delay), also under ``jit`` and ``vmap`` (any member); see
            :func:`jaxdelay.solve_dde`. ``False``: return the flagged :class:`Simulation`
            (``result``; NaN after the failure), for vmapped sweeps and the design layer.

    Returns:
        A :class:`Simulation`. Voltages are recomputed at the output times from the stored
        states: from the dense history (adaptive steps) or by linear interpolation of the grid
        (fixed steps; exact when tau/dt is an integer). After a failure (``result`` nonzero)
        q, qd, z and u are NaN at every output time past it, as in :func:`jaxdelay.solve_dde`:
        an adaptive ``saveat`` time beyond the last accepted step (``MAX_STEPS_REACHED``), or a
        fixed-step time after the first diverged state; the references stay (with
        ``throw=False``; by default a failure raises).

    Raises:
        ValueError: the inputs :func:`jaxdelay.solve_dde` refuses, and, before compiling, a
            simulation whose memory estimate (the solver's arrays and the Simulation's, per
            output time) exceeds the bound of :mod:`jaxdelay.solver.memory` (half the device's or
            the physical memory, or ``JAXDELAY_MEMORY_LIMIT``).
        SolverFailedError: ``throw=True`` and the simulation failed (see ``throw``).
    """
    check_throw(throw)
    loop = ClosedLoop(plant, controller, reference)
    n = plant.n
    if x0 is None:
        x0 = rest_state(reference)
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    if x0.shape != (2 * n,):
        raise ValueError(f"x0 must have shape ({2 * n},); got {x0.shape}")
    y0 = jnp.concatenate([x0, jnp.zeros(controller.state_size)])
    _check_memory(loop, tau, t1, dt, max_delay, saveat, max_steps)
    if dt is None:
        sol = solve_dde(
            loop,
            y0,
            tau,
            t1,
            method=method,
            rtol=rtol,
            atol=atol,
            saveat=saveat,
            jump_times=reference.jump_times(),
            max_steps=max_steps,
            max_delay=max_delay,
            divergence_bound=divergence_bound,
            throw=False,
        )
        sim = _post_process(loop, sol.ts, sol.xs, y0, sol, sol.dense)
    else:
        sol = solve_dde(
            loop,
            y0,
            tau,
            t1,
            dt,
            method="ros2" if method is None else method,
            max_delay=max_delay,
            divergence_bound=divergence_bound,
            throw=False,
        )
        sim = _post_process(loop, sol.ts, sol.xs, y0, sol, None)
    if not throw:
        return sim
    return throw_if_failed(
        sim,
        sim.result,
        sim.divergence_time,
        lambda: time_reached(sol, 0.0),
        what="simulate",
        t1=t1,
        max_steps=max_steps if dt is None else None,
    )


def _check_memory(loop: ClosedLoop, tau, t1, dt, max_delay, saveat, max_steps) -> None:
    """Refuse a simulation whose arrays would not fit (see :mod:`jaxdelay.solver.memory`): the
    solver's, and per saved time the delayed state, q, qd, q_ref, qd_ref and u of the
    :class:`Simulation`. Inputs that :func:`jaxdelay.solve_dde` refuses are left to it, so that
    its message names them."""
    ny, nj = loop.size, loop.plant.n
    per_point = ny + 5 * nj
    if not isinstance(t1, int | float) or not 0.0 < t1 < math.inf:
        return
    if dt is None:
        if saveat is not None and jnp.ndim(saveat) != 1:
            return
        if not isinstance(max_steps, int) or max_steps < 1:
            return
        saved = max_steps + 1 if saveat is None else jnp.shape(saveat)[0]
        estimate = adaptive_estimate(ny, max_steps, saved, per_point=per_point)
        what = f"simulate with max_steps = {max_steps} (state size {ny}, {saved} saved times)"
    else:
        if isinstance(tau, AbstractDelay):  # its bound sizes the history
            delay = max(tau.max_delay, max_delay if isinstance(max_delay, int | float) else 0.0)
        else:
            delay = max_delay if max_delay is not None else tau if is_concrete(tau) else None
        if not isinstance(dt, int | float) or not 0.0 < dt <= t1 or delay is None:
            return
        delay = float(np.asarray(delay))
        n_steps, h = fixed_step_grid(0.0, t1, dt)
        if n_steps > MAX_FIXED_STEPS or not 0.0 <= delay < math.inf:
            return
        estimate = fixed_step_estimate(ny, n_steps, ring_size(delay, t1, h), per_point=per_point)
        what = (
            f"simulate with t1 = {t1:g} and dt = {dt:g} ({n_steps} steps, state size {ny}, history "
            f"over min(tau, t1) = {min(delay, t1):g} s)"
        )
    check_memory(estimate, what)


@eqx.filter_jit
def _post_process(loop, ts, ys, y0, sol, dense):
    n = loop.plant.n
    td = ts - sol.tau
    # the loop starts at t = 0 (ts[0] is a saveat time, not necessarily 0)
    if dense is None:
        delayed = jax.vmap(
            lambda col, past: jnp.where(td <= 0.0, past, jnp.interp(td, ts, col)),
            in_axes=(1, 0),
            out_axes=1,
        )(ys, y0)
    else:
        delayed = jnp.where((td <= 0.0)[:, None], y0, dense.evaluate(td))
    u, _ = jax.vmap(loop.inputs)(ts, ys, delayed)
    # where the solver left NaN (after a failure, or a time never reached) the voltage is NaN
    # too: a PD's voltage reads only the delayed state, which would still look like data
    u = jnp.where(jnp.any(jnp.isnan(ys), axis=1, keepdims=True), jnp.nan, u)
    refs = jax.vmap(loop.reference)(ts)
    q, qd = split_state(ys[:, : 2 * n])
    return Simulation(
        ts,
        q,
        qd,
        refs.q,
        refs.qd,
        u,
        ys[:, 2 * n :],
        sol.result,
        sol.divergence_time,
        sol.tau,
        sol.num_steps,
        sol.num_rejected,
    )
