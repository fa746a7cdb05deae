"""``solve_dde``: ``x'(t) = f(t, x(t), x(t - tau), args)`` by fixed steps or adaptive Rodas4.

Fixed steps (``dt`` given): one compiled ``lax.scan`` over a ring-buffer history (RK4 or ROS2).
Adaptive steps (``dt=None``, tolerances ``rtol``, ``atol``): :mod:`jaxdelay.solver.adaptive`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.validate import (
    check_delay,
    check_int,
    check_static_float,
    is_concrete,
    warn_if_float32,
)

from .adaptive import adaptive_solve
from .delays import AbstractDelay, ConstantDelay, as_traced, breakpoint_schedule, pad_schedule
from .history import ConstantHistory, RingHistory
from .memory import (
    MAX_FIXED_STEPS,
    adaptive_estimate,
    check_memory,
    fixed_step_estimate,
    fixed_step_grid,
    ring_size,
)
from .rk4 import RK4
from .ros2 import ROS2
from .solution import (
    RESULTS,
    Solution,
    divergence_flags,
    nan_after_divergence,
    throw_if_failed,
    time_reached,
)
from .stepper import AbstractStepper

__all__ = ["METHODS", "check_throw", "solve_dde", "stepper_for"]

#: the fixed-step methods by name: the one place where a ``method=`` string becomes a stepper
METHODS: dict[str, Callable[[], AbstractStepper]] = {
    "rk4": RK4,
    "ros2": ROS2,
    "ros2-frozen": functools.partial(ROS2, frozen=True),
}


def stepper_for(method: str | AbstractStepper | None) -> AbstractStepper:
    """The fixed-step stepper for ``method``: a stepper instance, a name of :data:`METHODS`,
    or ``None`` (RK4)."""
    if isinstance(method, AbstractStepper):
        return method
    if method is None:
        return RK4()
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(
            f"method must be one of {sorted(METHODS)} or a stepper instance, got {method!r}."
        )
    return METHODS[method]()


def _floats_to_arrays(tree):
    """Python floats in ``args`` become arrays, so new values do not recompile."""
    return jax.tree_util.tree_map(
        lambda leaf: jnp.asarray(leaf) if isinstance(leaf, float) else leaf, tree
    )


@eqx.filter_jit
def _solve(
    stepper: AbstractStepper,
    vector_field: Callable,
    past,
    tau,
    args,
    *,
    t0: float,
    dtype,
    h: float,
    n_steps: int,
    buffer_size: int,
    segment: int,
    max_delay: float,
    divergence_bound: float = math.inf,
    delay: AbstractDelay | None = None,
):
    x0 = jnp.asarray(past(jnp.asarray(t0, dtype)), dtype)
    n = x0.shape[0]
    if delay is not None:
        # a time-varying delay: tau is tau(t0) (for the stepper's init), and each stage reads
        # the ring buffer at its own t - tau(t) (checked in [0, max_delay] on the host)
        tau = jnp.asarray(delay(jnp.asarray(t0, dtype)), dtype)
    tau_ok = (tau >= 0.0) & (tau <= max_delay)
    tau_c = jnp.clip(tau, 0.0, max_delay)
    r = tau_c / h if delay is None else _DelayInSteps(delay, t0, h, max_delay)
    # grid point -1 (the past at t0 - h, with its derivative) is pushed by step 0; it is
    # read only when extrapolating over the first step (tau < h)
    t_m1 = jnp.asarray(t0 - h, dtype)
    x_m1, f_m1 = jax.jvp(past, (t_m1,), (jnp.ones_like(t_m1),))
    x_m1, f_m1 = jnp.asarray(x_m1, dtype), jnp.asarray(f_m1, dtype)
    stepper = stepper.init(vector_field, args, jnp.asarray(t0, dtype), x0, past(t0 - tau_c))
    xb0 = jnp.zeros((buffer_size, n), dtype)
    n_seg = -(-n_steps // segment)

    # History buffer design: a ring buffer of M = ceil(max_delay/h) + 3 grid points in the
    # scan carry, written ONCE per step, first (grid point k-1), and read afterwards.
    # Measured (2 CPU cores, RK4, vmap batch 256, n = 4, max_delay = 1000 steps): writing
    # after the first-stage reads (the natural order) made XLA copy both buffers twice per
    # step, 3340 us/step growing linearly with max_delay; write-first plus an
    # optimization_barrier gives 75 us/step independent of max_delay (0.1 s .. 1 s), vs
    # 13.5 us/step for the same RK4 scan with no delay (x_delayed = x): ratio 5.6, the
    # cost of the 4 batched gathers and Hermite evaluations per stage, no buffer copy.
    def step(carry, k):
        x, (xb, fb), (x_prev, f_prev) = carry
        xb, fb = RingHistory.push(xb, fb, k - 1, x_prev, f_prev)
        hist = RingHistory(
            xb=xb,
            fb=fb,
            head=k,
            x_head=x,
            f_head=jnp.zeros_like(x),
            past=past,
            t0=t0,
            h=h,
            linear=stepper.linear_history,
        )
        x_new, f_k = stepper.step(vector_field, args, k, t0, h, r, x, hist)
        active = k < n_steps
        # padded steps past t1 (k >= n_steps) keep the state (they are dropped below)
        x_new = jnp.where(active, x_new, x)
        return (x_new, (xb, fb), (x, f_k)), x_new

    # Outer scan over segments of `segment` steps, its body checkpointed: reverse mode
    # stores one carry (state + ring buffer) per segment and recomputes one segment at a
    # time, so memory is O(N/segment * M n + segment * per-step residuals).
    @jax.checkpoint
    def run_segment(carry, seg):
        ks = seg * segment + jnp.arange(segment, dtype=jnp.int32)
        return jax.lax.scan(step, carry, ks)

    _, xs = jax.lax.scan(
        run_segment, (x0, (xb0, xb0), (x_m1, f_m1)), jnp.arange(n_seg, dtype=jnp.int32)
    )
    xs = jnp.concatenate([x0[None], xs.reshape(n_seg * segment, n)[:n_steps]], axis=0)
    ts = t0 + h * jnp.arange(n_steps + 1, dtype=dtype)
    if delay is not None:
        tau_c = jax.vmap(delay)(ts)  # the delay at each output time
    # the divergence is found once on the trajectory, not in every step of the scan
    result = divergence_flags(xs, divergence_bound)
    result = result | jnp.where(tau_ok, 0, RESULTS.DELAY_OUT_OF_RANGE)
    xs, t_div = nan_after_divergence(ts, xs, divergence_bound)
    return Solution(
        ts=ts,
        xs=xs,
        result=result.astype(jnp.int32),
        divergence_time=t_div,
        tau=tau_c,
        num_steps=jnp.asarray(n_steps, jnp.int32),
        num_rejected=jnp.asarray(0, jnp.int32),
        dt=h,
    )


class _DelayInSteps(eqx.Module):
    """``r(u) = tau(t) / h`` at the grid coordinate ``u = (t - t0) / h`` of a stage (fixed steps
    with a time-varying delay: :func:`jaxdelay.solver.stepper.stage_delayed` calls it)."""

    delay: AbstractDelay
    t0: float = eqx.field(static=True)
    h: float = eqx.field(static=True)
    max_delay: float = eqx.field(static=True)

    def __call__(self, u):
        t = self.t0 + u * self.h
        # clipped as a constant delay is: the buffer holds max_delay
        return jnp.clip(t - self.delay.delayed_time(t), 0.0, self.max_delay) / self.h


@eqx.filter_jit
def _solve_adaptive(
    vector_field,
    past,
    tau,
    args,
    rtol,
    atol,
    jump_times,
    saveat,
    dt0,
    *,
    t0,
    t1,
    max_steps,
    max_delay,
    divergence_bound,
    delay=None,
    schedule=None,
):
    dtype = tau.dtype
    if delay is not None:
        # tau is the delay's lower bound tau_min > 0 (the step bound); valid by construction
        tau_ok, tau_c = jnp.asarray(True), tau
    elif max_delay is None:
        tau_ok, tau_c = tau >= 0.0, jnp.maximum(tau, 0.0)
    else:
        tau_ok = (tau >= 0.0) & (tau <= max_delay)
        tau_c = jnp.clip(tau, 0.0, max_delay)
    out = adaptive_solve(
        vector_field,
        past,
        tau_c,
        args,
        t0=t0,
        t1=t1,
        rtol=rtol,
        atol=atol,
        jump_times=jump_times,
        max_steps=max_steps,
        dt0=dt0,
        divergence_bound=divergence_bound,
        delay=delay,
        schedule=schedule,
    )
    dense = out.dense
    if saveat is None:
        # t0, then the end of every accepted step; padding repeats the final point
        k = jnp.arange(max_steps)
        done = k < dense.num_steps
        ts = jnp.concatenate(
            [jnp.asarray([t0], dtype), jnp.where(done, dense.t_start + dense.h, out.t_final)]
        )
        # x(t0) is out.x_final while the record is empty (no step accepted)
        first = jnp.where(dense.num_steps > 0, dense.x0[0], out.x_final)
        xs = jnp.concatenate(
            [first[None], jnp.where(done[:, None], dense.x1, out.x_final[None, :])]
        )
        reached = jnp.ones(ts.shape, bool)  # every row is t0 or an accepted step's end
    else:
        ts = saveat
        # an empty record (no step accepted) has no dense output: x(t0) is out.x_final
        xs = jnp.where(dense.num_steps > 0, dense.evaluate(saveat), out.x_final[None, :])
        # a saved time past the last accepted step was never reached: the dense output there
        # is an extrapolated cubic (finite numbers that read as data), so it becomes NaN
        reached = ts <= out.t_final
    # the saved states are checked as the accepted steps were: x(t0), or a dense output between
    # two steps, beyond the bound is a divergence too, and the earlier of the two times counts
    result = out.result | divergence_flags(jnp.where(reached[:, None], xs, 0.0), divergence_bound)
    xs_kept, t_saved = nan_after_divergence(ts, xs, divergence_bound, valid=reached)
    if saveat is not None:
        # (without saveat nothing follows a failure: the loop stopped at it, and the padding
        # repeats the final state at the final time)
        xs = jnp.where(reached[:, None], xs_kept, jnp.nan)
    result = result | jnp.where(tau_ok, 0, RESULTS.DELAY_OUT_OF_RANGE)
    if delay is not None:
        tau_c = jax.vmap(delay)(ts)  # the delay at each output time
    return Solution(
        ts=ts,
        xs=xs,
        result=result.astype(jnp.int32),
        divergence_time=jnp.minimum(out.divergence_time, t_saved),
        tau=tau_c,
        num_steps=dense.num_steps,
        num_rejected=out.num_rejected,
        dense=dense,
    )


# --- argument checks (host side, before compiling) ------------------------------------


def check_throw(throw) -> None:
    """``throw`` must be a Python or NumPy bool: it chooses the program, so it is never traced."""
    if not isinstance(throw, bool | np.bool_):
        raise ValueError(f"throw must be True or False, got {throw!r}.")


def _check_divergence_bound(bound) -> float:
    """``None`` (no bound: only non-finite states count as divergence) or a float > 0."""
    if bound is None:
        return math.inf
    return check_static_float("divergence_bound", bound, positive=True)


def _check_inputs(
    vector_field: Callable,
    history,
    tau,
    t1,
    dt,
    args,
    method: str | AbstractStepper | None,
    t0,
    max_delay,
):
    """Validate the arguments; return ``(t0, t1, dt, max_delay, n, dtype)`` as host values.

    Raises:
        ValueError: naming the offending argument (see :func:`solve_dde`).
    """
    adaptive = dt is None
    if adaptive:
        if method not in (None, "rodas4"):
            raise ValueError(
                f"method={method!r} is a fixed-step method: give dt, or leave method=None "
                "(adaptive Rodas4, error-controlled by rtol and atol)."
            )
    else:
        stepper_for(method)  # an unknown name is refused before anything is traced
    if not callable(vector_field):
        raise ValueError("vector_field must be callable f(t, x, x_delayed, args).")
    t0 = check_static_float("t0", t0)
    t1 = check_static_float("t1", t1)
    if not adaptive:
        dt = check_static_float("dt", dt, positive=True)
    if t1 <= t0:
        raise ValueError(f"t1 must be > t0 (t0={t0}), got t1={t1}.")
    # the rule: dt may shrink to fit the span (h = (t1 - t0) / ceil((t1 - t0) / dt)), but a dt
    # larger than the span would silently become a single step of another size
    if not adaptive and dt > (t1 - t0) * (1 + 1e-12):
        raise ValueError(
            f"dt must be <= t1 - t0 = {t1 - t0} (at least one whole step in the span), got dt={dt}."
        )
    warn_if_float32("solve_dde")

    # --- tau and max_delay -----------------------------------------------------------
    check_delay("tau", tau)
    tau_concrete = is_concrete(tau)
    if tau_concrete:
        tau_val = float(np.asarray(tau))
    if max_delay is None and adaptive:
        pass  # the adaptive history is every accepted step, not sized by the delay
    elif max_delay is None:
        if not tau_concrete:
            raise ValueError(
                "max_delay is required when tau is traced (under jit/vmap/grad): it fixes "
                "the history buffer size. Pass max_delay=<Python float >= every tau>."
            )
        max_delay = tau_val
    else:
        max_delay = check_static_float("max_delay", max_delay)
        if max_delay < 0.0:
            raise ValueError(f"max_delay must be >= 0, got {max_delay}.")
        if tau_concrete and tau_val > max_delay:
            raise ValueError(f"tau={tau_val} exceeds max_delay={max_delay}.")

    # --- history ---------------------------------------------------------------------
    if callable(history):
        try:
            out = jax.eval_shape(history, jnp.asarray(t0, float))
        except Exception as err:
            raise ValueError(f"history(t) could not be evaluated: {err}") from err
        if not hasattr(out, "shape") or len(out.shape) != 1:
            raise ValueError(
                f"history(t) must return shape (n,), got {getattr(out, 'shape', type(out))}."
            )
        n = out.shape[0]
        dtype = jnp.result_type(out.dtype, float)
        probe = []
        for s in (t0, t0 - (max_delay or 0.0)):
            value = history(jnp.asarray(s, float))
            if is_concrete(value):
                probe.append((s, np.asarray(value)))
        for s, value in probe:
            if not np.all(np.isfinite(value)):
                raise ValueError(f"history has non-finite values at t={s}: {value}.")
    else:
        shape = jnp.shape(history)
        if len(shape) != 1:
            raise ValueError(
                f"history must be an array of shape (n,) (constant past) or a callable "
                f"t -> (n,), got shape {shape}."
            )
        n = shape[0]
        dtype = jnp.result_type(jnp.asarray(history).dtype, float)
        if is_concrete(history) and not np.all(np.isfinite(np.asarray(history))):
            raise ValueError(f"history has non-finite values: {np.asarray(history)}.")
    if n == 0:
        raise ValueError("history must have at least one component (n >= 1).")

    # --- vector field ----------------------------------------------------------------
    x_struct = jax.ShapeDtypeStruct((n,), dtype)
    t_struct = jax.ShapeDtypeStruct((), dtype)
    out = jax.eval_shape(vector_field, t_struct, x_struct, x_struct, args)
    if not hasattr(out, "shape") or tuple(out.shape) != (n,):
        raise ValueError(
            f"vector_field must return shape ({n},) (the state's shape), got "
            f"{getattr(out, 'shape', type(out))}."
        )
    return t0, t1, dt, max_delay, n, dtype


def _check_adaptive_options(rtol, atol, saveat, jump_times, max_steps, dt0, t0, t1):
    """Validate the adaptive-step options of :func:`solve_dde`; return ``(rtol, atol)``."""
    rtol = 1e-6 if rtol is None else rtol
    atol = 1e-9 if atol is None else atol
    for name, value in (("rtol", rtol), ("atol", atol)):
        if is_concrete(value):
            arr = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}.")
            if name == "rtol" and arr.shape != ():
                raise ValueError(f"rtol must be a scalar, got shape {arr.shape}.")
    if is_concrete(rtol) and is_concrete(atol):
        if float(np.asarray(rtol)) == 0.0 and np.any(np.asarray(atol) == 0.0):
            raise ValueError("rtol and atol cannot both be 0 (no error would be accepted).")
    check_int("max_steps", max_steps, 1)
    if dt0 is not None:
        check_static_float("dt0", dt0, positive=True)
    if saveat is not None:
        if jnp.ndim(saveat) != 1 or jnp.shape(saveat)[0] < 1:
            raise ValueError(f"saveat must be a 1-D array of times, got shape {jnp.shape(saveat)}.")
        if is_concrete(saveat):
            ts = np.asarray(saveat, dtype=float)
            if ts.min() < t0 or ts.max() > t1 or not np.all(np.isfinite(ts)):
                raise ValueError(f"saveat times must lie in [t0, t1] = [{t0}, {t1}].")
    if np.ndim(jump_times) > 1:
        raise ValueError(f"jump_times must be a 1-D array, got shape {np.shape(jump_times)}.")
    return rtol, atol


def _fixed_step_plan(n, t0, t1, dt, max_delay, checkpoint_every, rtol, atol, saveat):
    """``(n_steps, h, buffer_size, segment)`` of a fixed-step solve, its options checked (the
    constant and the time-varying delay share it)."""
    if rtol is not None or atol is not None or saveat is not None:
        raise ValueError("rtol, atol and saveat are for adaptive steps: leave dt=None to use them.")
    if checkpoint_every is not None:
        check_int("checkpoint_every", checkpoint_every, 1)
    n_steps, h = fixed_step_grid(t0, t1, dt)
    if n_steps > MAX_FIXED_STEPS:
        raise ValueError(
            f"dt = {dt:g} gives ceil((t1 - t0) / dt) = {n_steps} steps over t1 - t0 = "
            f"{t1 - t0:g}; at most {MAX_FIXED_STEPS} steps fit the solver's int32 step index: "
            "raise dt or shorten the span"
        )
    # a delay beyond the span reads only the initial history: the buffer is capped at the span
    buffer_size = ring_size(max_delay, t1 - t0, h)
    check_memory(
        fixed_step_estimate(n, n_steps, buffer_size),
        f"solve_dde with t1 - t0 = {t1 - t0:g} and dt = {dt:g} ({n_steps} steps, state size {n}, "
        f"history over min(max_delay, t1 - t0) = {min(max_delay, t1 - t0):g})",
    )
    # reverse mode stores N / segment carries (each holding the M-point ring buffer) plus one
    # segment of per-step residuals: segment ~ sqrt(N M) balances the two
    segment = checkpoint_every or max(1, math.ceil(math.sqrt(n_steps * buffer_size)))
    return n_steps, h, buffer_size, min(segment, n_steps)


def solve_dde(
    vector_field: Callable[[Any, jax.Array, jax.Array, Any], jax.Array],
    history: jax.Array | Callable[[Any], jax.Array],
    tau: float | jax.Array,
    t1: float,
    dt: float | None = None,
    *,
    args: Any = None,
    method: str | AbstractStepper | None = None,
    rtol: float | None = None,
    atol: float | jax.Array | None = None,
    saveat=None,
    jump_times=(),
    max_steps: int = 4096,
    dt0: float | None = None,
    t0: float = 0.0,
    max_delay: float | None = None,
    checkpoint_every: int | None = None,
    divergence_bound: float | None = None,
    throw: bool = True,
) -> Solution:
    """Solve ``x'(t) = f(t, x(t), x(t - tau), args)`` on ``[t0, t1]``.

    Two paths:

    - **adaptive** (``dt=None``, the default): Rodas4, an L-stable, stiffly accurate Rosenbrock
      pair of order 4(3) with error control (``rtol``, ``atol``; defaults ``1e-6``, ``1e-9``),
      steps cut to land on every breakpoint (``t0 + k tau``, the ``jump_times`` and their
      propagation ``t_j + k tau``) and to ``h <= tau``, and a dense output that is the delayed
      state's history. See :mod:`jaxdelay.solver.adaptive`. Output at ``saveat`` (an array of
      times in ``[t0, t1]``) or at the steps taken; ``sol.dense.evaluate(t)`` anywhere.
    - **fixed step** (``dt`` given): ``method`` ``"rk4"`` (default) or ``"ros2"`` on the grid
      ``t0 + k h``; first order at a jump of the vector field that falls between grid points.

    Args:
        vector_field: ``f(t, x, x_delayed, args) -> dx/dt``; ``t`` scalar, ``x`` and
            ``x_delayed`` shape ``(n,)``, returns shape ``(n,)``.
        history: the past ``x(t)`` for ``t <= t0``: an array of shape ``(n,)`` (constant
            past) or a callable ``t -> (n,)``. The initial state is ``history(t0)``.
        tau: delay ``>= 0`` (same time unit as ``t``), scalar; may be traced (jit, vmap,
            grad). Need not be a multiple of ``dt``; delayed states come from an
            interpolant of the stored steps (cubic Hermite for RK4, linear for ROS2, see
            :mod:`jaxdelay.solver.history`), so the solution is differentiable in ``tau``.
            Or a typed delay ``tau(t)`` (:mod:`jaxdelay.solver.delays`): ``ConstantDelay`` (the
            float's path and numbers), ``SampleAndHold``, ``PiecewiseConstantDelay``,
            ``SmoothDelay``, with static parameters. Adaptive steps step onto its jumps and their
            propagation (``t - tau(t) = s``, a host-side schedule) and bound ``h <= tau_min``
            (``tau_min > 0`` required); fixed steps read every stage at its own ``t - tau(t)``
            (first order where ``tau`` jumps off the grid). ``sol.tau`` is then ``tau`` at each
            output time, and no derivative flows to the delay's parameters.
        t1: final time (static Python float, ``> t0``).
        dt: fixed step (static, ``> 0``), or ``None`` for adaptive steps. The step used is
            ``h = (t1 - t0) / N`` with ``N = ceil((t1 - t0) / dt)``, so that ``t1`` is on the
            grid.
        args: pytree passed to ``vector_field`` (may be traced / vmapped / differentiated).
        method: fixed steps: a stepper instance (``RK4()``, ``ROS2()``, ``ROS2(jacobian=J)``,
            ``ROS2(frozen=True)``) or its name in :data:`METHODS`: ``"rk4"`` (explicit, order
            4; the default), ``"ros2"`` (Rosenbrock, L-stable, order 2, for stiff problems),
            ``"ros2-frozen"`` (ROS2 with the Jacobian fixed at the initial state). Adaptive
            steps: ``None`` or ``"rodas4"``.
        rtol, atol: adaptive steps: relative and absolute tolerances of the local error
            (``atol`` a scalar or one per state component, in the state's units; may be traced).
        saveat: adaptive steps: ``(K,)`` output times in ``[t0, t1]`` (may be traced); default:
            the steps taken.
        jump_times: times where ``f`` jumps in ``t`` (a step reference): the solver steps onto
            them (evaluating the left limit just before) and onto ``t_j + k tau``.
        max_steps: adaptive steps: bound on step attempts (static); it sizes the output,
            which is also the delayed state's history (every accepted step is kept, so no
            number of steps per delay is too many).
        dt0: adaptive steps: first step size; default from Hairer & Wanner's heuristic.
        t0: initial time (static Python float).
        max_delay: static Python float ``>= tau``; fixes the history buffer size
            ``ceil(min(max_delay, t1 - t0) / h) + 3`` (a delay beyond the span reads only
            ``history``, so the span is all the buffer needs). Defaults to ``tau`` when ``tau``
            is concrete; it is required when ``tau`` is traced. A traced ``tau`` outside
            ``[0, max_delay]`` is clipped and flagged in ``Solution.result``.
        checkpoint_every: steps per checkpointed segment (static int); default
            ``ceil(sqrt(N M))``, M the buffer length. Reverse-mode memory is about
            ``N / checkpoint_every`` ring buffers plus ``checkpoint_every`` steps of
            residuals.
        divergence_bound: static float > 0 or ``None``: a state with a component beyond it
            in absolute value counts as diverged (``RESULTS.BOUND_EXCEEDED``), so that a
            blow-up is flagged before it overflows; ``None``: only non-finite states count.
        throw: ``True`` (default, as diffrax's ``diffeqsolve``): a solve that fails
            (``DIVERGED``, ``BOUND_EXCEEDED`` or ``MAX_STEPS_REACHED``) raises
            :class:`~jaxdelay.SolverFailedError`, naming the flags, the time reached or the
            divergence time, and what to change; also under ``jit`` (the error then comes out of
            the compiled call, a ``JaxRuntimeError`` holding the message) and under ``vmap``,
            where it raises if **any** member fails. ``False``: return the flagged result
            (``sol.result``; NaN after the failure), for vmapped sweeps and optimisers that
            handle failures themselves. ``DELAY_OUT_OF_RANGE`` alone never raises.

    Returns:
        :class:`Solution` with ``ts`` ``(N+1,)``, ``xs`` ``(N+1, n)``, ``result`` and
        ``divergence_time``. With ``throw=False`` a failure is only flagged: inspect
        ``sol.result`` or call ``sol.raise_if_failed()`` on the host. After a failure every
        output past it is NaN (see :class:`RESULTS`): an adaptive ``saveat`` time beyond the
        last accepted step, and a fixed-step state after the first diverged one.

    Memory: checked on the host before compiling (:mod:`jaxdelay.solver.memory`): the history
    (fixed steps ``2 M n`` words, adaptive ``max_steps (4 n + 2)``) and the outputs must fit in
    half the device's or the physical memory, or in ``JAXDELAY_MEMORY_LIMIT`` (bytes, or with a
    suffix ``K``, ``M``, ``G``, ``T``; ``inf``: no check). Under ``vmap`` the check sees one
    member; a caller that batches (the command line does) checks the batch.

    Delays shorter than the step: the delayed point then lies in the current step, and
    is taken from the extrapolated Hermite interpolant of the last stored step, blended
    continuously onto the current stage value (see :mod:`jaxdelay.solver.history`); the
    method's order is kept for smooth solutions, and ``tau = 0`` reproduces the ODE
    ``x' = f(t, x, x)`` exactly (same stages as the underlying ODE method).

    Raises:
        ValueError: before compiling, naming the argument, for ``tau < 0``, ``dt <= 0``,
            ``t1 <= t0``, non-finite or wrongly shaped history, a vector field whose output
            shape differs from the state's, an unknown ``method``, ``tau > max_delay``, or
            a traced ``tau`` without ``max_delay``. Values are checked only when concrete.
            Also a ``dt`` that gives more than :data:`~jaxdelay.solver.memory.MAX_FIXED_STEPS`
            (2**30) steps, and a solve whose memory estimate exceeds the bound (one line naming
            the parameters, the estimate and the bound).
        SolverFailedError: ``throw=True`` and the solve failed (see ``throw``).
    """
    if isinstance(tau, ConstantDelay):
        # a typed constant delay is the plain float: the same code path and the same numbers
        # (max_delay stays None when the delay's bound is the delay itself, as for the float:
        # the same static arguments, so the same compiled program)
        if _is_traced_constant(tau) or max_delay is not None or tau.max_delay > tau.tau_min:
            max_delay = _larger(max_delay, tau.max_delay)
        tau = tau.tau
    elif isinstance(tau, AbstractDelay):
        return _solve_time_varying(
            vector_field, history, tau, t1, dt, args=args, method=method, rtol=rtol, atol=atol,
            saveat=saveat, jump_times=jump_times, max_steps=max_steps, dt0=dt0, t0=t0,
            max_delay=max_delay, checkpoint_every=checkpoint_every,
            divergence_bound=divergence_bound, throw=throw,
        )  # fmt: skip
    t0, t1, dt, max_delay, n, dtype = _check_inputs(
        vector_field, history, tau, t1, dt, args, method, t0, max_delay
    )
    check_throw(throw)
    past = history if callable(history) else ConstantHistory(jnp.asarray(history, dtype))
    if dt is None:
        rtol, atol = _check_adaptive_options(rtol, atol, saveat, jump_times, max_steps, dt0, t0, t1)
        n_saved = max_steps + 1 if saveat is None else jnp.shape(saveat)[0]
        check_memory(
            adaptive_estimate(n, max_steps, n_saved),
            f"solve_dde with max_steps = {max_steps} (state size {n}, {n_saved} saved times)",
        )
        sol = _solve_adaptive(
            vector_field,
            past,
            jnp.asarray(tau, dtype),
            _floats_to_arrays(args),
            jnp.asarray(rtol, dtype),
            jnp.asarray(atol, dtype),
            jnp.asarray(jump_times, dtype).reshape(-1),
            None if saveat is None else jnp.asarray(saveat, dtype),
            None if dt0 is None else jnp.asarray(dt0, dtype),
            t0=t0,
            t1=t1,
            max_steps=max_steps,
            max_delay=max_delay,
            divergence_bound=_check_divergence_bound(divergence_bound),
        )
        return _thrown(sol, t0, t1, max_steps) if throw else sol
    n_steps, h, buffer_size, segment = _fixed_step_plan(
        n, t0, t1, dt, max_delay, checkpoint_every, rtol, atol, saveat
    )

    sol = _solve(
        stepper_for(method),
        vector_field,
        past,
        jnp.asarray(tau, dtype),
        _floats_to_arrays(args),
        t0=t0,
        dtype=dtype,
        h=h,
        n_steps=n_steps,
        buffer_size=buffer_size,
        segment=segment,
        max_delay=max_delay,
        divergence_bound=_check_divergence_bound(divergence_bound),
    )
    return _thrown(sol, t0, t1, None) if throw else sol


def _is_traced_constant(delay: ConstantDelay) -> bool:
    """A :class:`ConstantDelay` whose ``tau`` is traced (its ``max_delay`` is then required)."""
    return not is_concrete(delay.tau)


def _larger(max_delay, bound: float) -> float:
    """The user's ``max_delay`` (checked by :func:`_check_inputs`) or, if larger or absent, the
    delay's own bound."""
    if max_delay is None or not isinstance(max_delay, int | float | np.floating):
        return bound if max_delay is None else max_delay
    return max(float(max_delay), bound)


def _solve_time_varying(
    vector_field, history, delay: AbstractDelay, t1, dt, *, args, method, rtol, atol, saveat,
    jump_times, max_steps, dt0, t0, max_delay, checkpoint_every, divergence_bound, throw,
) -> Solution:  # fmt: skip
    """:func:`solve_dde` with a time-varying delay ``tau(t)`` (an :class:`AbstractDelay`).

    Adaptive steps: the breakpoints are the host-side schedule of
    :func:`~jaxdelay.solver.delays.breakpoint_schedule` (``t0``, ``jump_times`` and the delay's
    own jumps, propagated through ``t - tau(t) = s``), the steps are bounded by
    ``h <= tau_min``, and every stage reads the dense history at its own ``t - tau(t)``. Fixed
    steps: every stage reads the ring buffer at its own ``t - tau(t)``; first order where ``tau``
    jumps between grid points (as at any jump of ``f``).
    """
    if not is_concrete(delay):
        raise ValueError(
            f"tau={type(delay).__name__}(...) holds traced values: a time-varying delay's "
            "breakpoints are computed on the host before compiling. Build the delay from "
            "concrete values (inside the jitted function is fine), not from jit/vmap arguments."
        )
    max_delay = _larger(max_delay, delay.max_delay)
    # the checks of a constant delay, at the largest delay (history back to t0 - max_delay)
    t0, t1, dt, max_delay, n, dtype = _check_inputs(
        vector_field, history, max_delay, t1, dt, args, method, t0, max_delay
    )
    check_throw(throw)
    delay.check_span(t0, t1)
    past = history if callable(history) else ConstantHistory(jnp.asarray(history, dtype))
    bound = _check_divergence_bound(divergence_bound)
    if dt is not None:
        n_steps, h, buffer_size, segment = _fixed_step_plan(
            n, t0, t1, dt, max_delay, checkpoint_every, rtol, atol, saveat
        )
        sol = _solve(
            stepper_for(method),
            vector_field,
            past,
            jnp.asarray(delay.tau_min, dtype),
            _floats_to_arrays(args),
            t0=t0,
            dtype=dtype,
            h=h,
            n_steps=n_steps,
            buffer_size=buffer_size,
            segment=min(segment, n_steps),
            max_delay=max_delay,
            divergence_bound=bound,
            delay=as_traced(delay),
        )
        return _thrown(sol, t0, t1, None) if throw else sol
    if delay.tau_min <= 0.0:
        raise ValueError(
            f"the adaptive solver (dt=None) needs a time-varying delay bounded below, tau(t) >= "
            f"tau_min > 0 (its steps are bounded by tau_min so that every delayed time lies in a "
            f"completed step); got tau_min={delay.tau_min}. Use fixed steps (dt=...) for delays "
            "that reach 0."
        )
    rtol, atol = _check_adaptive_options(rtol, atol, saveat, jump_times, max_steps, dt0, t0, t1)
    if not is_concrete(jump_times):
        raise ValueError(
            "jump_times must be concrete with a time-varying delay: the breakpoint schedule is "
            "computed on the host before compiling."
        )
    times, is_jump = pad_schedule(
        *breakpoint_schedule(delay, t0, t1, np.asarray(jump_times), max_steps)
    )
    n_saved = max_steps + 1 if saveat is None else jnp.shape(saveat)[0]
    check_memory(
        adaptive_estimate(n, max_steps, n_saved),
        f"solve_dde with max_steps = {max_steps} (state size {n}, {n_saved} saved times)",
    )
    sol = _solve_adaptive(
        vector_field,
        past,
        jnp.asarray(delay.tau_min, dtype),
        _floats_to_arrays(args),
        jnp.asarray(rtol, dtype),
        jnp.asarray(atol, dtype),
        jnp.zeros((0,), dtype),  # the jump times are in the schedule
        None if saveat is None else jnp.asarray(saveat, dtype),
        None if dt0 is None else jnp.asarray(dt0, dtype),
        t0=t0,
        t1=t1,
        max_steps=max_steps,
        max_delay=max_delay,
        divergence_bound=bound,
        delay=as_traced(delay),
        schedule=(jnp.asarray(times, dtype), jnp.asarray(is_jump)),
    )
    return _thrown(sol, t0, t1, max_steps) if throw else sol


def _thrown(sol: Solution, t0: float, t1: float, max_steps: int | None) -> Solution:
    """``sol``, after raising :class:`~jaxdelay.SolverFailedError` if it failed (``throw``)."""
    return throw_if_failed(
        sol,
        sol.result,
        sol.divergence_time,
        lambda: time_reached(sol, t0),
        what="solve_dde",
        t1=t1,
        max_steps=max_steps,
    )
