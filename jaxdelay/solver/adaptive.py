r"""Adaptive, error-controlled Rodas4 for ``x'(t) = f(t, x(t), x(t - tau), args)``.

One ``equinox.internal.while_loop`` (checkpointed, so reverse-mode differentiable with memory
bounded by its checkpoints) over attempted steps:

1. **Step size.** The proposal ``h`` is cut to land exactly on the next *breakpoint* and on
   ``t1``, and to ``h <= tau`` when ``tau > 0`` (so every delayed state comes from a completed
   step: no extrapolation, no iteration).
2. **Breakpoints** (where the solution loses smoothness): the declared jump times ``t_j`` of the
   vector field in ``t`` (a step reference) and ``t0``, propagated to every ``t_j + k tau``,
   ``k >= 0``. For a retarded equation a jump in ``x^{(m)}`` at ``t_j`` becomes one in
   ``x^{(m+1)}`` at ``t_j + tau``, and after ``order`` delays it is below the method's order; but
   when the delayed term drives a stiff, algebraically slaved component (motor velocities under
   a delayed velocity gain) the loop behaves like a neutral equation and the
   jump recurs at every echo, so no ``k`` is dropped (``h <= tau`` already puts a step boundary
   in every delay interval, so this costs nothing extra). A step that ends on a declared jump
   evaluates its ``c = 1`` stages at the left limit of the jump time.
3. **Step.** Rodas4 (:mod:`jaxdelay.solver.rodas4`) with the exact Jacobian ``df/dx`` (plus
   ``df/dx_delayed`` when ``tau == 0``: then the problem is the ODE ``x' = f(t, x, x)``), the
   time derivative ``f_t`` through the history, and the delayed state read from the dense output
   of the accepted steps (:class:`jaxdelay.solver.solution.DenseSolution`).
4. **Control.** Weighted RMS norm of the error estimate,
   ``err = rms(U_6 / (atol + rtol max(|x|, |x_new|)))``; accept if ``err <= 1``; new size by the
   PI controller of Gustafsson (exponents ``0.7 / 4`` and ``0.4 / 4``), safety 0.9, factor in
   ``[0.2, 6]`` (at most 1 after a rejection). Gradients are not taken through the controller
   (its proposals are ``stop_gradient``-ed), but a step cut to land on a breakpoint keeps the
   breakpoint's dependence on ``tau``: the mesh moves with the kinks, and the gradient is that of
   the discrete solution on that moving mesh (discretise-then-optimise, as diffrax's default
   adjoint), checked against finite differences and closed forms in the tests.

Every accepted step's dense output is written to one record of ``max_steps`` steps, the
:class:`~jaxdelay.solver.solution.DenseSolution`, which is both the delayed state's history and
the solution's dense output. The history therefore reaches back to ``t0`` whatever the number of
steps per delay (a ring buffer of the last steps, as this solver had before, overflows at tight
tolerances: over 3000 steps fall in one delay of the paper's PD loop at rtol 1e-9), and memory is
bounded by ``max_steps``. The step holding each delayed time is found by a binary search of the
step start times (one search for stage 0, one for the five later stages). Inside the checkpointed
loop the record's arrays are write-once buffers (step ``i`` is written when accepted and read
only by later steps), so reverse mode keeps them once instead of in every checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp

from .rodas4 import RODAS4, RosenbrockTableau, rosenbrock_step, stage_times
from .solution import RESULTS, DenseSolution

__all__ = ["adaptive_solve", "next_breakpoint", "next_scheduled_breakpoint"]

_SAFETY = 0.9
_FACTOR_MIN = 0.2
_FACTOR_MAX = 6.0
_PI_BETA1 = 0.7
_PI_BETA2 = 0.4


def next_breakpoint(t, t1, tau, sources, source_is_jump):
    """The first breakpoint after ``t``: ``min(t1, min_j,k {s_j + k tau > t})``, ``k >= 0``.

    ``sources``: ``(J,)`` the initial time and the declared jump times; ``k`` is unbounded, since
    a loop whose delayed term acts on a stiff, algebraically slaved variable (a delayed velocity
    gain on stiff motors) carries a jump forward undamped in smoothness, delay after
    delay. Returns ``(time, is_jump)``; ``is_jump`` when that time is a declared jump
    (``k = 0``), so the step ending there takes the jump's left limit.
    """
    positive = tau > 0.0
    safe_tau = jnp.where(positive, tau, 1.0)
    # k of the first echo after t, found without gradient; the time itself is s_j + k tau, so a
    # step that lands on it moves with tau
    k = jax.lax.stop_gradient(jnp.floor((t - sources) / safe_tau) + 1.0)
    k = jnp.maximum(k, 0.0)
    echo = sources + k * safe_tau
    # an echo within rounding of t has been reached (a step onto it may land an ulp short)
    reached = t + 1e-13 * jnp.maximum(jnp.abs(t), 1.0)
    k = jnp.where(jax.lax.stop_gradient(echo) <= reached, k + 1.0, k)
    echo = sources + k * safe_tau
    # tau == 0: a jump does not propagate; only the jumps still ahead count
    candidate = jnp.where(positive, echo, jnp.where(sources > reached, sources, jnp.inf))
    is_jump = source_is_jump & ((k == 0.0) | ~positive)
    first = jnp.min(candidate)
    # an echo of t0 can coincide with a declared jump (t_j = k tau): the jump's left limit wins
    is_jump = jnp.any(is_jump & (jax.lax.stop_gradient(candidate) <= first + (reached - t)))
    at_end = t1 <= first
    return jnp.where(at_end, t1, first), is_jump & ~at_end


def next_scheduled_breakpoint(t, t1, times, is_jump):
    """The first of the sorted breakpoint ``times`` after ``t`` (a time-varying delay's schedule,
    :func:`jaxdelay.solver.delays.breakpoint_schedule`, which ends with ``t1``), and whether it is
    a jump of ``f``. Returns ``(time, is_jump)`` as :func:`next_breakpoint` does."""
    # a breakpoint within rounding of t has been reached (as in next_breakpoint)
    reached = t + 1e-13 * jnp.maximum(jnp.abs(t), 1.0)
    # compare_all: one vectorised comparison instead of a loop of bisection steps
    method = "compare_all" if times.shape[0] <= 4096 else "scan"
    i = jnp.searchsorted(times, jax.lax.stop_gradient(reached), side="right", method=method)
    i = jnp.minimum(i, times.shape[0] - 1)
    first = jnp.minimum(times[i], t1)
    return first, is_jump[i] & (first < t1)


class _State(eqx.Module):
    t: jax.Array
    x: jax.Array
    h: jax.Array  # proposed size of the next step
    err_prev: jax.Array  # error of the last accepted step (PI control)
    rejected_last: jax.Array
    # every accepted step: the delayed state's history and the output (write-once buffers)
    steps: DenseSolution
    n_rejected: jax.Array
    result: jax.Array
    divergence_time: jax.Array


class AdaptiveOutput(eqx.Module):
    """What the adaptive loop returns: the dense solution, counts, status and final point."""

    dense: DenseSolution
    num_rejected: jax.Array
    result: jax.Array
    divergence_time: jax.Array
    t_final: jax.Array
    x_final: jax.Array


def _rms_norm(v):
    return jnp.sqrt(jnp.mean(v * v))


def _initial_step(x0, f0, x0_second_derivative, rtol, atol, order):
    """Hairer-Wanner's starting step heuristic (Solving ODEs I, Section II.4).

    Their ``d2`` is a finite difference of ``f`` along an explicit Euler probe, an estimate of
    ``|x''|``; here ``x''`` is exact, ``J f + f_t`` from the first step's Jacobian, so the
    heuristic costs no evaluation of the vector field (a probe evaluation outside the loop
    added one more trace of ``f`` to the compiled program).
    """
    scale = atol + rtol * jnp.abs(x0)
    d0 = _rms_norm(x0 / scale)
    d1 = _rms_norm(f0 / scale)
    h0 = jnp.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
    d2 = _rms_norm(x0_second_derivative / scale)
    big = jnp.maximum(d1, d2)
    h1 = jnp.where(big <= 1e-15, jnp.maximum(1e-6, h0 * 1e-3), (0.01 / big) ** (1.0 / (order + 1)))
    return jnp.minimum(100.0 * h0, h1)


def adaptive_solve(
    vector_field: Callable,
    past: Callable,
    tau,
    args,
    *,
    t0: float,
    t1: float,
    rtol,
    atol,
    jump_times,
    max_steps: int,
    dt0=None,
    divergence_bound: float = float("inf"),
    tableau: RosenbrockTableau = RODAS4,
    loop_kind: str = "checkpointed",
    delay=None,
    schedule=None,
) -> AdaptiveOutput:
    """The adaptive loop (see the module docstring); call it inside ``jit``.

    ``loop_kind``: the ``equinox.internal.while_loop`` kind; ``"checkpointed"`` (reverse mode,
    no forward mode) or ``"lax"`` (forward mode, ``jax.jvp``/``jax.jacfwd``; no reverse mode):
    see :mod:`jaxdelay.solver.adaptive_gradient`.

    A time-varying delay: ``delay`` (a :class:`~jaxdelay.solver.delays.AbstractDelay`) gives the
    delayed times ``t - tau(t)``, ``tau`` is then its lower bound ``tau_min > 0`` (the step bound
    ``h <= tau_min`` keeps every delayed time in a completed step), and ``schedule``, a pair
    ``(times, is_jump)`` of sorted arrays ending with ``t1``, replaces the echoes ``t_j + k tau``
    as the breakpoints (``jump_times`` are then already in it). ``delay=None``: the constant delay
    ``tau``, exactly as before.
    """
    if delay is None:

        def delayed_time(s):
            return s - tau

    else:
        delayed_time = delay.delayed_time
        sched_times, sched_jump = schedule
    dtype = jnp.result_type(tau)
    x0 = jnp.asarray(past(jnp.asarray(t0, dtype)), dtype)
    n = x0.shape[0]
    t0a = jnp.asarray(t0, dtype)
    t1a = jnp.asarray(t1, dtype)
    no_delay = tau == 0.0
    sources = jnp.concatenate([t0a[None], jnp.asarray(jump_times, dtype).reshape(-1)])
    source_is_jump = jnp.arange(sources.shape[0]) > 0
    rtol = jnp.asarray(rtol, dtype)
    atol = jnp.broadcast_to(jnp.asarray(atol, dtype), (n,))

    def delayed(steps, s, x_stage, idx):
        # tau == 0: the delayed state is the stage state itself (the ODE x' = f(t, x, x))
        return jnp.where(no_delay, x_stage, steps.delayed_state(s, past, t0, idx))

    # without dt0 the first attempt takes its size from its own Jacobian (see _initial_step)
    h_init = jnp.asarray(jnp.nan if dt0 is None else dt0, dtype)

    def body(state: _State) -> _State:
        t, x, steps = state.t, state.x, state.steps

        # --- f, df/dx and df/dt at (t, x) ------------------------------------------------
        # the step holding the delayed time of stage 0
        step_of_t = steps.step_of(delayed_time(t))

        def f_of_state_time(z, tt):
            # the delayed state moves with t (through the history) but not with x, except
            # for tau == 0, where it is the state itself
            xd = delayed(steps, delayed_time(tt), z, step_of_t)
            return vector_field(tt, z, jnp.where(no_delay, z, xd), args)

        # one batched JVP (the vector field is traced once for all three)
        basis = jnp.eye(n + 1, dtype=dtype)
        f0s, tangents = jax.vmap(lambda v: jax.jvp(f_of_state_time, (x, t), (v[:n], v[n])))(basis)
        f0, jac, f_t = f0s[0], tangents[:n].T, tangents[n]

        # --- step size: proposal, delay bound, next breakpoint, end ---------------------
        h = state.h
        if dt0 is None:
            first = jax.lax.stop_gradient(jnp.isnan(h))
            h_first = _initial_step(x, f0, jac @ f0 + f_t, rtol, atol, tableau.order)
            h = jnp.where(first, jax.lax.stop_gradient(h_first), h)
        proposed = h
        h = jnp.where(no_delay, h, jnp.minimum(h, tau))
        if delay is None:
            next_bp, next_is_jump = next_breakpoint(t, t1a, tau, sources, source_is_jump)
        else:
            next_bp, next_is_jump = next_scheduled_breakpoint(t, t1a, sched_times, sched_jump)
        on_bp = jax.lax.stop_gradient(next_bp - t <= h * (1.0 + 1e-8))
        # the controller's choice is not differentiated, but a step that lands on a breakpoint
        # t_j + k tau moves with it, so the mesh follows the kinks it was built to resolve
        h = jnp.where(on_bp, next_bp - t, jax.lax.stop_gradient(h))
        t_end = jnp.where(on_bp, next_bp, t + h)
        # left limit when the step ends on a declared jump of f in t
        t_end_value = jax.lax.stop_gradient(t_end)
        ulp_below = jnp.nextafter(t_end_value, jnp.asarray(-jnp.inf, dtype)) - t_end_value
        end_stage_time = jnp.where(on_bp & next_is_jump, t_end + ulp_below, t_end)

        # --- one Rodas4 step -----------------------------------------------------------
        # the steps holding the delayed times of the later stages, in one vectorised search
        # (one search per stage, inside the stage loop, made the common case 10-25 % slower)
        later = steps.step_of(delayed_time(stage_times(tableau, t, h, end_stage_time)[1:]))
        query_steps = jnp.concatenate([step_of_t[None], later])

        def stage_field(i, ts, xs):
            return vector_field(ts, xs, delayed(steps, delayed_time(ts), xs, query_steps[i]), args)

        step = rosenbrock_step(tableau, stage_field, t, x, h, jac, f0, f_t, end_stage_time)

        # --- error control -------------------------------------------------------------
        scale = atol + rtol * jnp.maximum(jnp.abs(x), jnp.abs(step.x_new))
        err = _rms_norm(step.error / scale)
        finite = jnp.all(jnp.isfinite(step.x_new)) & jnp.isfinite(err)
        accept = finite & (err <= 1.0)
        err_safe = jnp.where(finite, jnp.maximum(err, 1e-10), 1e10)
        q = tableau.error_order + 1.0
        factor = _SAFETY * err_safe ** (-_PI_BETA1 / q) * state.err_prev ** (_PI_BETA2 / q)
        factor = jnp.clip(factor, _FACTOR_MIN, _FACTOR_MAX)
        factor = jnp.where(accept, factor, jnp.minimum(factor, 1.0))
        factor = jnp.where(accept & state.rejected_last, jnp.minimum(factor, 1.0), factor)
        factor = jnp.where(accept, factor, jnp.minimum(factor, 0.5))
        # a step cut short (by a breakpoint or by h <= tau) says little about the size the error
        # allows: after an accepted cut step keep the previous proposal, scaled down only if
        # even the short step's error asked for it (otherwise, with breakpoints a few ulps to
        # milliseconds apart, the proposal would collapse to the gaps between them)
        cut = h < proposed
        h_next = h * factor
        h_next = jnp.where(
            accept & cut, jnp.maximum(h_next, proposed * jnp.minimum(factor, 1.0)), h_next
        )
        h_next = jax.lax.stop_gradient(h_next)

        # --- bookkeeping ---------------------------------------------------------------
        steps = steps.write(accept, t, h, x, step.x_new, step.k1, step.k2)
        result = state.result
        # a step size collapsing to rounding level, or a step that no longer advances t: a
        # finite-time blow-up (or an error test that cannot be met); reported as diverged
        collapsed = ~accept & (h_next <= 1e-14 * jnp.maximum(jnp.abs(t), 1.0))
        diverged = collapsed | (accept & (t_end <= t))
        # every accepted state is checked; the loop stops at the first failure, and the saved
        # times past it are NaN (solve_dde), not the last step's cubic extrapolated
        beyond = accept & (jnp.max(jnp.abs(step.x_new)) > divergence_bound)
        result = result | jnp.where(diverged, RESULTS.DIVERGED, 0)
        result = result | jnp.where(beyond, RESULTS.BOUND_EXCEEDED, 0)
        # the time of the first state beyond the bound is the accepted step's end (as on the
        # fixed-step grid); a collapse happens at t, where the step could not advance
        t_failed = jnp.where(beyond & ~diverged, t_end, t)
        divergence_time = jnp.where(
            (diverged | beyond) & jnp.isinf(state.divergence_time), t_failed, state.divergence_time
        )
        return _State(
            t=jnp.where(accept, t_end, t),
            x=jnp.where(accept, step.x_new, x),
            h=h_next,
            err_prev=jnp.where(accept, err_safe, state.err_prev),
            rejected_last=~accept,
            steps=steps,
            n_rejected=state.n_rejected + (~accept).astype(jnp.int32),
            result=result,
            divergence_time=divergence_time,
        )

    def cond(state: _State):
        return (state.t < t1a) & (state.result == 0)

    init = _State(
        t=t0a,
        x=x0,
        h=h_init,
        err_prev=jnp.asarray(1.0, dtype),
        rejected_last=jnp.asarray(False),
        steps=DenseSolution.empty(max_steps, n, dtype),
        n_rejected=jnp.asarray(0, jnp.int32),
        result=jnp.asarray(0, jnp.int32),
        divergence_time=jnp.asarray(jnp.inf, dtype),
    )
    final = eqxi.while_loop(
        cond,
        body,
        init,
        max_steps=max_steps,
        buffers=lambda s: s.steps.arrays(),
        kind=loop_kind,
    )
    result = final.result | jnp.where(
        (final.t < t1a) & (final.result == 0), RESULTS.MAX_STEPS_REACHED, 0
    )
    return AdaptiveOutput(
        dense=final.steps,
        num_rejected=final.n_rejected,
        result=result.astype(jnp.int32),
        divergence_time=final.divergence_time,
        t_final=final.t,
        x_final=final.x,
    )
