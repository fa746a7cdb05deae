"""Solution pytree and status codes of :func:`jaxdelay.solver.solve_dde`."""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from equinox.internal import buffer_at_set, unvmap_any

from jaxdelay.validate import is_concrete

from .rodas4 import dense_output

__all__ = [
    "RESULTS",
    "THROW_FLAGS",
    "DenseSolution",
    "Solution",
    "SolverFailedError",
    "diverged",
    "divergence_flags",
    "failure_message",
    "nan_after_divergence",
    "raise_if_failed",
    "throw_if_failed",
    "time_reached",
]


class RESULTS(enum.IntFlag):
    """Bit flags stored in :attr:`Solution.result` (``0`` means success).

    - ``SUCCESSFUL = 0``: every stored state is finite and the delay was in range.
    - ``DIVERGED = 1``: a non-finite state appeared; :attr:`Solution.divergence_time`
      is the first grid time at which it did.
    - ``DELAY_OUT_OF_RANGE = 2``: the (traced) delay was negative or larger than
      ``max_delay``; it was clipped to ``[0, max_delay]``, so the trajectory is the
      solution for the clipped delay, not the requested one.
    - ``BOUND_EXCEEDED = 4``: a state's largest component passed ``divergence_bound``
      (``max_i |x_i| > bound``) while still finite: divergence before overflow.
      :attr:`Solution.divergence_time` is the first grid time of either kind of divergence.
    - ``MAX_STEPS_REACHED = 16`` (adaptive steps): ``max_steps`` step attempts did not reach
      ``t1``; the solution is valid up to the last accepted step.

    **After a failure the outputs are NaN**, so that no number past it can be read as data:

    - adaptive steps stop at the first divergence (the step beyond ``divergence_bound`` is kept,
      a non-finite one is not) or at ``max_steps``; every ``saveat`` time past the last accepted
      step is NaN (without ``saveat`` the output holds only accepted steps, padded by repeating
      the final state at its time, ``ts[-1]``);
    - fixed steps integrate the whole grid, and every state after the first diverged one (at
      :attr:`Solution.divergence_time`, kept) is NaN: the arithmetic after a blow-up is not a
      solution (and overflows to inf and NaN anyway, a little later);
    - ``DELAY_OUT_OF_RANGE`` alone fills nothing: the trajectory is the clipped delay's.

    Both paths flag a saved state beyond the bound as the accepted steps are flagged, and
    :attr:`Solution.divergence_time` is the earliest such time. (A loss on a trajectory that
    diverged inside its horizon is therefore NaN, not a huge finite number.)

    **By default a failure raises** (``throw=True`` of :func:`~jaxdelay.solve_dde` and
    :func:`~jaxdelay.simulate`, as diffrax's): :class:`SolverFailedError` on
    ``DIVERGED``, ``BOUND_EXCEEDED`` or ``MAX_STEPS_REACHED`` (:data:`THROW_FLAGS`), naming the
    flags, the time reached or the divergence time, and what to change. ``throw=False`` returns
    the flagged, NaN-filled result instead (what a vmapped sweep or an optimiser wants, since a
    vmapped ``throw=True`` raises if any member fails).

    Flags combine with bitwise or (``3`` = both of the first two; ``RESULTS(3)`` names them),
    which is why this is an :class:`enum.IntFlag` and not an ``eqx.Enumeration``: an
    Enumeration holds one value per run, and a solve can fail in several ways at once. The
    stored ``result`` is a plain int32 array, so it is batched by ``vmap`` like any field.
    """

    SUCCESSFUL = 0
    DIVERGED = 1
    DELAY_OUT_OF_RANGE = 2
    BOUND_EXCEEDED = 4
    MAX_STEPS_REACHED = 16

    @staticmethod
    def describe(code: int) -> str:
        """Human-readable description of a result code."""
        flags = RESULTS(int(code))
        if flags == RESULTS.SUCCESSFUL:
            return "successful"
        return ", ".join(_DESCRIPTIONS[flag] for flag in RESULTS if flag and flag in flags)


_DESCRIPTIONS = {
    RESULTS.DIVERGED: "diverged (non-finite state)",
    RESULTS.DELAY_OUT_OF_RANGE: "delay outside [0, max_delay] (clipped)",
    RESULTS.BOUND_EXCEEDED: "diverged (state beyond divergence_bound)",
    RESULTS.MAX_STEPS_REACHED: "max_steps reached before t1 (raise max_steps or loosen rtol)",
}

#: the flags on which :func:`~jaxdelay.solve_dde` and :func:`~jaxdelay.simulate` raise by default
#: (``throw=True``): the outputs stop being a solution before ``t1``. ``DELAY_OUT_OF_RANGE``
#: alone does not raise: a traced delay is clipped and the trajectory is the clipped delay's.
THROW_FLAGS = RESULTS.DIVERGED | RESULTS.BOUND_EXCEEDED | RESULTS.MAX_STEPS_REACHED


def diverged(x, bound) -> jax.Array:
    """True where the state ``x`` (last axis: components) is non-finite or has a component
    beyond ``bound`` in absolute value (the two kinds of divergence of :class:`RESULTS`)."""
    return ~jnp.all(jnp.isfinite(x), axis=-1) | (jnp.max(jnp.abs(x), axis=-1) > bound)


def divergence_flags(xs, bound) -> jax.Array:
    """The :class:`RESULTS` divergence flags of a trajectory ``xs`` ``(N+1, n)``: ``DIVERGED``
    if a state is non-finite, ``BOUND_EXCEEDED`` if a finite state passed ``bound``."""
    finite = jnp.all(jnp.isfinite(xs), axis=-1)
    beyond = finite & (jnp.max(jnp.abs(jnp.where(finite[:, None], xs, 0.0)), axis=-1) > bound)
    return jnp.where(jnp.all(finite), 0, RESULTS.DIVERGED) | jnp.where(
        jnp.any(beyond), RESULTS.BOUND_EXCEEDED, 0
    )


def nan_after_divergence(ts, xs, bound, valid=None) -> tuple[jax.Array, jax.Array]:
    """``(xs, t_div)``: the saved states ``xs`` ``(K, n)`` at times ``ts`` ``(K,)`` (any order)
    with every state saved after the first diverged one (non-finite or beyond ``bound``) set to
    NaN, and that first time (``inf`` if none).

    The diverged state itself is kept, so the blow-up shows; what comes after it is the
    arithmetic of a failed run, not a solution, and NaN cannot be read as data. ``valid``
    ``(K,)``: the rows that count (an adaptive solve's reached times); the others are left as
    they are.
    """
    bad = diverged(xs, bound)
    if valid is not None:
        bad = bad & valid
    t_div = jnp.min(jnp.where(bad, ts, jnp.inf))
    return jnp.where((ts > t_div)[:, None], jnp.nan, xs), t_div


def _count_at_or_below(sorted_values: jax.Array, s) -> jax.Array:
    """Number of entries of the ascending ``sorted_values`` ``(S,)`` that are ``<= s``, for each
    element of ``s`` (any shape): a binary search, one gather per halving, in a ``fori_loop``.

    Written out instead of ``jnp.searchsorted``: with its NaN-aware total-order comparison,
    unrolled, the adaptive solve's own part (measured with a linear vector field) took 3.5 s of
    CPU time to compile, 2.1 s with this loop, and the solve was not slower. No NaN reaches
    here: unused entries are ``inf`` and the query times are finite.
    """
    size = sorted_values.shape[0]
    bits = size.bit_length()  # 2**(bits - 1) is the largest power of two <= size

    def halve(j, count):
        # include entries [count, count + step) when the last of them is <= s
        candidate = count + jnp.left_shift(1, bits - 1 - j)
        last = sorted_values[jnp.minimum(candidate, size) - 1]
        return jnp.where((candidate <= size) & (last <= s), candidate, count)

    count = jnp.zeros(jnp.shape(s), jnp.int32)
    return jax.lax.fori_loop(0, bits, halve, count)


class SolverFailedError(RuntimeError):
    """Raised on the host by :meth:`Solution.raise_if_failed`."""


class DenseSolution(eqx.Module):
    """The accepted steps of an adaptive solve with their dense output (Rodas4's extension).

    One record serves twice: inside the solver it is the delayed state's history (every accepted
    step is kept, so any ``t - tau`` back to ``t0`` is found, whatever the number of steps per
    delay), and afterwards it is the solution's dense output. Inside the solver's checkpointed
    loop the arrays are write-once buffers: step ``i`` is written when it is accepted and read
    only by later steps, which is what lets reverse mode reuse them instead of checkpointing them.

    Attributes:
        t_start, h: ``(S,)`` start and size of each step (``S = max_steps``; ``t_start`` is
            ``inf`` past ``num_steps``).
        x0, x1, k1, k2: ``(S, n)`` the dense-output vectors of each step.
        num_steps: int32, number of accepted steps.
    """

    t_start: jax.Array
    h: jax.Array
    x0: jax.Array
    x1: jax.Array
    k1: jax.Array
    k2: jax.Array
    num_steps: jax.Array

    @classmethod
    def empty(cls, size: int, n: int, dtype) -> DenseSolution:
        zeros = jnp.zeros((size, n), dtype)
        return cls(
            t_start=jnp.full((size,), jnp.inf, dtype),
            h=jnp.ones((size,), dtype),
            x0=zeros,
            x1=zeros,
            k1=zeros,
            k2=zeros,
            num_steps=jnp.asarray(0, jnp.int32),
        )

    def step_of(self, s) -> jax.Array:
        """Index of the step holding each time in ``s`` (any shape): the last step starting at
        or before it.

        A binary search of the sorted start times (unused entries are ``inf``), clamped to the
        accepted steps: inside the solver's loop the entries past ``num_steps`` may already hold
        later steps (when reverse mode recomputes a step), and the clamp makes the search find
        the same step either way.
        """
        idx = _count_at_or_below(self.t_start[...], s) - 1
        return jnp.clip(idx, 0, jnp.maximum(self.num_steps - 1, 0))

    def _dense(self, idx, theta) -> jax.Array:
        return dense_output(theta, self.x0[idx], self.x1[idx], self.k1[idx], self.k2[idx])

    def evaluate(self, t) -> jax.Array:
        """x(t) for times ``t`` of any shape inside the solved interval -> ``t.shape + (n,)``.

        Order-3 accurate between steps and exact (the step values) on them; differentiable in
        ``t`` and in everything the solve depends on. Past the last accepted step the cubic is
        extrapolated: :func:`~jaxdelay.solve_dde` sets its ``saveat`` outputs there to NaN.
        """
        t = jnp.asarray(t, self.x0.dtype)
        flat = t.reshape(-1)
        idx = self.step_of(flat)
        # not clipped to [0, 1]: a clip's derivative is halved exactly on a step boundary, where
        # outputs at breakpoints sit (times outside the solved interval extrapolate the cubic)
        theta = ((flat - self.t_start[idx]) / self.h[idx])[:, None]
        return self._dense(idx, theta).reshape(*t.shape, self.x0.shape[-1])

    def delayed_state(self, s, past: Callable, t0: float, idx=None) -> jax.Array:
        """The history at a scalar time ``s``: ``past(s)`` at or before ``t0`` (and before the
        first step is accepted), else the dense output of the step holding ``s``.

        ``idx``: that step's index when the caller found it already (by :meth:`step_of`, for
        several times in one search); it carries no derivative, so a caller may search at the
        primal time and differentiate in ``s`` here.
        """
        in_past = (s <= t0) | (self.num_steps == 0)
        idx = self.step_of(s) if idx is None else idx
        # theta is in [0, 1] by construction and not clipped (see evaluate). Zero in the unused
        # branch, where the step may be an unwritten one (t_start = inf): no inf or NaN reaches
        # the gradient through the where below.
        theta = jnp.where(in_past, 0.0, (s - self.t_start[idx]) / self.h[idx])
        # the past for s <= t0 (argument clamped so the unused branch stays finite)
        x_past = jnp.asarray(past(jnp.minimum(s, t0)), self.x0.dtype)
        return jnp.where(in_past, x_past, self._dense(idx, theta))

    def arrays(self) -> tuple:
        """The per-step arrays (the solver loop's write-once buffers)."""
        return (self.t_start, self.h, self.x0, self.x1, self.k1, self.k2)

    def write(self, pred, t, h, x0, x1, k1, k2) -> DenseSolution:
        """Store one step at index ``num_steps`` where ``pred`` (an accepted step)."""
        i = self.num_steps

        def put(buf, value):
            return buffer_at_set(buf, i, value, pred=pred)

        return DenseSolution(
            t_start=put(self.t_start, t),
            h=put(self.h, h),
            x0=put(self.x0, x0),
            x1=put(self.x1, x1),
            k1=put(self.k1, k1),
            k2=put(self.k2, k2),
            num_steps=i + pred.astype(jnp.int32),
        )


class Solution(eqx.Module):
    """Trajectory of a DDE solve.

    Attributes:
        ts: output times, shape ``(K,)`` (time units of the vector field). Fixed steps: the
            grid ``t0 + k h``, ``k = 0..N``. Adaptive steps: the ``saveat`` times, or (without
            ``saveat``) ``t0`` and the end of every accepted step, padded to ``max_steps + 1``
            by repeating the final point (so ``ts[-1]``, ``xs[-1]`` are always the last state).
        xs: states at ``ts``, shape ``(K, n)``; ``xs[0]`` is ``history(t0)``. NaN after a
            failure: past the last accepted step, or after the first diverged state (see
            :class:`RESULTS`).
        result: int32 bit flags, see :class:`RESULTS` (``0`` = success).
        divergence_time: first time at which a state was non-finite or beyond
            ``divergence_bound`` (or the adaptive step size collapsed); ``inf`` if never
            (always finite or ``inf``, never NaN).
        tau: the delay used (after clipping to ``[0, max_delay]``).
        dt: the step actually taken, ``(t1 - t0) / N`` with ``N = ceil((t1 - t0)/dt)``;
            ``None`` for adaptive steps.
        num_steps, num_rejected: accepted and rejected steps (int32).
        dense: adaptive steps only: :class:`DenseSolution`, ``x(t)`` at any time by
            ``sol.dense.evaluate(t)``; ``None`` for fixed steps.

    Under ``jax.vmap`` every field gains the batch axes in front.
    """

    ts: jax.Array
    xs: jax.Array
    result: jax.Array
    divergence_time: jax.Array
    tau: jax.Array
    num_steps: jax.Array
    num_rejected: jax.Array
    dense: DenseSolution | None = None
    dt: float | None = eqx.field(static=True, default=None)

    @property
    def succeeded(self) -> jax.Array:
        """Boolean array (batched like ``result``): ``True`` where ``result == 0``."""
        return self.result == RESULTS.SUCCESSFUL

    def raise_if_failed(self) -> Solution:
        """On the host: raise :class:`SolverFailedError` if any solve failed.

        Must be called outside ``jit`` (it reads concrete values). Works on batched
        solutions (fails if any batch member failed). Returns ``self`` so it can be
        chained: ``sol = solve_dde(...).raise_if_failed()``.
        """
        raise_if_failed(self.result, self.divergence_time, what="solve_dde")
        return self


def raise_if_failed(result, divergence_time, *, what: str) -> None:
    """On the host: raise :class:`SolverFailedError` if any ``result`` code is not success.

    ``result`` and ``divergence_time`` are batched alike (any shape); the message names
    ``what`` failed, the first failed member's :class:`RESULTS` flags and divergence time, and
    how many batch members failed.
    """
    result = np.asarray(result)
    if np.all(result == RESULTS.SUCCESSFUL):
        return
    bad = np.flatnonzero(result.reshape(-1) != RESULTS.SUCCESSFUL)
    first = int(bad[0])
    code = int(result.reshape(-1)[first])
    t_div = float(np.broadcast_to(np.asarray(divergence_time), result.shape).reshape(-1)[first])
    where = "" if result.ndim == 0 else f" ({bad.size} of {result.size} batch members)"
    raise SolverFailedError(
        f"{what} failed{where}: {RESULTS.describe(code)}; first diverged state "
        f"at t = {t_div} (inf = none)."
    )


def time_reached(sol: Solution, t0: float) -> jax.Array:
    """The time up to which ``sol`` is a solution: the end of the last accepted step (adaptive
    steps; ``t0`` if none was accepted), or the grid's last time (fixed steps). Batched as
    ``sol`` is when called inside ``vmap``."""
    if sol.dense is None:
        return sol.ts[-1]
    dense = sol.dense
    last = jnp.maximum(dense.num_steps - 1, 0)
    end = dense.t_start[last] + dense.h[last]
    return jnp.where(dense.num_steps > 0, end, jnp.asarray(t0, end.dtype))


def failure_message(
    result, divergence_time, t_reached, *, what: str, t1: float, max_steps: int | None = None
) -> str | None:
    """The message of a failed solve (host values, batched alike, any shape), ``None`` when no
    ``result`` holds a :data:`THROW_FLAGS` flag.

    It names ``what`` failed (and which batch member, of how many failed), the first failed
    member's :class:`RESULTS` flags (:meth:`RESULTS.describe`), the divergence time or the time
    the solve reached, and what to change: ``max_steps`` or ``rtol`` for ``MAX_STEPS_REACHED``,
    the delay, gains or steps for a divergence, or ``throw=False`` for the flagged result.
    """
    result = np.asarray(result).astype(np.int64)
    failed = (result & int(THROW_FLAGS)) != 0
    if not np.any(failed):
        return None
    bad = np.flatnonzero(failed.reshape(-1))
    first = int(bad[0])
    code = int(result.reshape(-1)[first])
    t_div = float(np.broadcast_to(np.asarray(divergence_time), result.shape).reshape(-1)[first])
    t_end = float(np.broadcast_to(np.asarray(t_reached), result.shape).reshape(-1)[first])
    flags = RESULTS(code)
    member = ""
    if result.ndim:
        index = tuple(int(i) for i in np.unravel_index(first, result.shape))
        member = f" (batch member {index[0] if len(index) == 1 else index}; "
        member += f"{bad.size} of {result.size} failed)"
    text = [f"{what} failed{member}: {RESULTS.describe(code)} (result {code})."]
    todo = []
    if flags & (RESULTS.DIVERGED | RESULTS.BOUND_EXCEEDED):
        text.append(
            f"The first diverged state is at t = {t_div:.6g} (t1 = {t1:g}); every output after "
            "it is NaN."
        )
        todo.append(
            "check that the system is stable at this delay (a loop: its gains and delay), or take "
            "smaller steps (dt, rtol; an L-stable method for a stiff system)"
        )
    if flags & RESULTS.MAX_STEPS_REACHED:
        steps = "" if max_steps is None else f" = {max_steps}"
        text.append(
            f"The solve stopped at t = {t_end:.6g} of t1 = {t1:g} after max_steps{steps} step "
            "attempts; every output after it is NaN."
        )
        todo.append("raise max_steps, loosen rtol (and atol)")
    todo.append("pass throw=False to get the flagged result (its .result; see jaxdelay.RESULTS)")
    text.append("To go on: " + "; ".join(todo[:-1]) + "; or " + todo[-1] + ".")
    return " ".join(text)


def throw_if_failed(
    x, result, divergence_time, t_reached, *, what: str, t1: float, max_steps: int | None = None
):
    """``x`` (any pytree), after raising :class:`SolverFailedError` if a ``result`` holds a
    :data:`THROW_FLAGS` flag (the ``throw=True`` of :func:`~jaxdelay.solve_dde`); the message is
    :func:`failure_message`'s.

    Concrete results (an eager call) are checked on the host: the error is raised here, with
    this call's traceback. Traced ones (inside ``jit``, ``vmap``, ``grad``) are checked where
    the program runs, as ``equinox.error_if`` does: the arrays of ``x`` pass through a
    ``lax.cond`` on the failure (unbatched: any member of a ``vmap``) whose failing branch is a
    host callback that raises; the error then surfaces from the compiled call (a
    ``JaxRuntimeError`` whose message holds this one). The check is kept only if the returned
    ``x`` is used. Derivatives pass straight through (a ``custom_jvp``).

    ``t_reached`` may be a function of no arguments that returns it, called only when needed (a
    successful eager call computes nothing more than the read of ``result``).
    """
    message = functools.partial(failure_message, what=what, t1=t1, max_steps=max_steps)
    if is_concrete((result, divergence_time)):
        if np.all((np.asarray(result) & int(THROW_FLAGS)) == 0):
            return x
        t_reached = t_reached() if callable(t_reached) else t_reached
        raise SolverFailedError(message(result, divergence_time, t_reached))
    t_reached = t_reached() if callable(t_reached) else t_reached
    dynamic, static = eqx.partition(x, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    leaves = _checked_in_graph(message, tuple(leaves), result, divergence_time, t_reached)
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, list(leaves)), static)


def _checked_in_graph(message, leaves, result, divergence_time, t_reached):
    def raise_on_host(result, divergence_time, t_reached):
        text = message(result, divergence_time, t_reached)
        raise SolverFailedError(text or f"{message.keywords['what']} failed")

    @jax.custom_jvp
    def checked(leaves, result, divergence_time, t_reached):
        # unbatched: under vmap the cond stays a cond, so the callback runs only on a failure
        pred = unvmap_any((result & int(THROW_FLAGS)) != 0)
        struct = jax.eval_shape(lambda: leaves)

        def fail():
            return jax.pure_callback(
                raise_on_host,
                struct,
                result,
                divergence_time,
                t_reached,
                vmap_method="broadcast_all",
            )

        return jax.lax.cond(pred, fail, lambda: leaves)

    @checked.defjvp
    def checked_jvp(primals, tangents):
        return checked(*primals), tangents[0]

    return checked(leaves, result, divergence_time, t_reached)
